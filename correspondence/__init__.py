"""The dense-descriptor correspondence model: a small fully convolutional network that maps
an image to one unit vector per 4x4 cell, trained on the simulator's drawn instances so that
the same canonical place of a kind's objects (a loaf's corner, a bottle's shoulder) gets the
same vector on every instance. The tracker's `onnx_features` backend runs its export.

    /usr/bin/python3 -m correspondence.train --views target/sim/correspondence --out models/correspondence

(run from the repository root; see README.md in this folder).
"""
