#!/usr/bin/env python3
"""MediaPipe Hands for the demonstration tool's `mediapipe` backend: the palm detector and the
hand-landmark model that PyPI's `mediapipe` 0.10.21 wheel ships as .tflite, converted to ONNX
(opset 17) by tf2onnx, checked against the .tflite models on fixed inputs (to 1e-3), with the
fixtures the Rust tests use:

- models/mediapipe/{palm_detection_full,hand_landmark_full}.onnx and mediapipe_hands.card.json
  (source wheel and version, licence, sha256 of every file, the command);
- models/mediapipe/parity.npz: fixed inputs and the .tflite models' outputs;
- tools/demos/tests/fixtures/hands/: the two hand photos of Debian's opencv-doc package
  (handSrc.jpg, handDst.jpg; OpenCV's BSD licence) and MediaPipe's own Python output on them
  (`Hands(static_image_mode=True, max_num_hands=1, min_detection_confidence=0.5)`), as JSON.

Everything it installs goes into throw-away venvs under --work (mediapipe needs its own
numpy; tensorflow-cpu 2.15 and tf2onnx 1.16 another); nothing of it is needed to build or
test the project. Not run by CI.

    python3 scripts/models/convert_mediapipe_hands.py --work /tmp/mediapipe-convert
"""

import argparse
import hashlib
import json
import os
import subprocess
import sys
import textwrap

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
MEDIAPIPE = "mediapipe==0.10.21"
TF = ["tensorflow-cpu==2.15.1", "tf2onnx==1.16.1", "onnx==1.16.2", "onnxruntime==1.18.1", "numpy<2"]
MODELS = {
    "palm_detection_full": ("palm_detection", [1, 192, 192, 3]),
    "hand_landmark_full": ("hand_landmark", [1, 224, 224, 3]),
}
PHOTOS = ["handSrc.jpg", "handDst.jpg"]


def sh(*cmd, **kw):
    print("+", " ".join(cmd), flush=True)
    return subprocess.run(cmd, check=True, **kw)


def venv(path, packages):
    python = os.path.join(path, "bin", "python")
    if not os.path.exists(python):
        sh(sys.executable, "-m", "venv", path)
        sh(python, "-m", "pip", "install", "--quiet", *packages)
    return python


def sha256(path):
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


CONVERT_AND_CHECK = textwrap.dedent('''
    import json, subprocess, sys
    import numpy as np, onnxruntime as ort, tensorflow as tf
    modules, out, models = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
    rng = np.random.default_rng(11)
    fixture, worst = {}, {}
    for name, (folder, shape) in models.items():
        tflite = f"{modules}/{folder}/{name}.tflite"
        onnx = f"{out}/{name}.onnx"
        subprocess.run([sys.executable, "-m", "tf2onnx.convert", "--tflite", tflite, "--output", onnx,
                        "--opset", "17"], check=True)
        it = tf.lite.Interpreter(model_path=tflite)
        it.allocate_tensors()
        inp = it.get_input_details()[0]
        outs = sorted(it.get_output_details(), key=lambda d: d["name"])
        sess = ort.InferenceSession(onnx, providers=["CPUExecutionProvider"])
        onnx_outs = [o.name for o in sess.get_outputs()]
        x = rng.random(shape, dtype=np.float32)
        it.set_tensor(inp["index"], x)
        it.invoke()
        ref = [it.get_tensor(d["index"]) for d in outs]
        got = sess.run(None, {sess.get_inputs()[0].name: x})
        fixture[f"{name}/input"] = x
        for i, (r, d) in enumerate(zip(ref, outs)):
            # tflite's output order is by name; the ONNX outputs keep the tflite names' order.
            fixture[f"{name}/{onnx_outs[i]}"] = r
        worst[name] = max(float(np.abs(r - g).max()) for r, g in zip(ref, got))
    np.savez(f"{out}/parity.npz", **fixture)
    print(json.dumps(worst))
''')

MEDIAPIPE_PYTHON = textwrap.dedent('''
    import json, sys
    import cv2, mediapipe as mp
    out = {}
    with mp.solutions.hands.Hands(static_image_mode=True, max_num_hands=1, min_detection_confidence=0.5) as hands:
        for path in sys.argv[1:]:
            img = cv2.imread(path)
            h, w = img.shape[:2]
            r = hands.process(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            if not r.multi_hand_landmarks:
                out[path.rsplit("/", 1)[-1]] = None
                continue
            c = r.multi_handedness[0].classification[0]
            out[path.rsplit("/", 1)[-1]] = {
                "image_size": [w, h],
                "landmarks_px": [[l.x * w, l.y * h] for l in r.multi_hand_landmarks[0].landmark],
                "handedness": c.label, "handedness_score": c.score,
            }
    print(json.dumps(out, indent=2))
''')


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--work", required=True, help="scratch directory for the venvs and downloads")
    args = p.parse_args()
    work = os.path.abspath(args.work)
    os.makedirs(work, exist_ok=True)
    mp_python = venv(os.path.join(work, "mediapipe-venv"), [MEDIAPIPE])
    tf_python = venv(os.path.join(work, "tf-venv"), TF)
    modules = subprocess.run([mp_python, "-c", "import mediapipe, os; print(os.path.dirname(mediapipe.__file__))"],
                             check=True, capture_output=True, text=True).stdout.strip() + "/modules"
    out = os.path.join(ROOT, "models", "mediapipe")
    os.makedirs(out, exist_ok=True)
    worst = json.loads(sh(tf_python, "-c", CONVERT_AND_CHECK, modules, out, json.dumps(MODELS),
                          capture_output=True, text=True).stdout.strip().splitlines()[-1])
    for name, w in worst.items():
        print(f"{name}: max |onnx - tflite| on fixed inputs = {w:.2e}")
        if w > 1e-3:
            sys.exit(f"error: {name}: the ONNX conversion differs from the .tflite model by {w}")

    # The two photos from Debian's opencv-doc package, and MediaPipe's Python output on them.
    fixtures = os.path.join(ROOT, "tools", "demos", "tests", "fixtures", "hands")
    os.makedirs(fixtures, exist_ok=True)
    deb_dir = os.path.join(work, "opencv-doc")
    os.makedirs(deb_dir, exist_ok=True)
    if not any(f.endswith(".deb") for f in os.listdir(deb_dir)):
        sh("apt-get", "download", "opencv-doc", cwd=deb_dir)
    deb = os.path.join(deb_dir, next(f for f in os.listdir(deb_dir) if f.endswith(".deb")))
    html = "./usr/share/doc/opencv-doc/opencv4/html/"
    extract = os.path.join(deb_dir, "x")
    os.makedirs(extract, exist_ok=True)
    tar = subprocess.Popen(["dpkg-deb", "--fsys-tarfile", deb], stdout=subprocess.PIPE)
    sh("tar", "-x", "-C", extract, *[html + f for f in PHOTOS], stdin=tar.stdout)
    photos = []
    for f in PHOTOS:
        dest = os.path.join(fixtures, f)
        with open(os.path.join(extract, html, f), "rb") as src, open(dest, "wb") as dst:
            dst.write(src.read())
        photos.append(dest)
    said = sh(mp_python, "-c", MEDIAPIPE_PYTHON, *photos, capture_output=True, text=True).stdout
    with open(os.path.join(fixtures, "mediapipe_python.json"), "w") as f:
        f.write(said)
    deb_name = os.path.basename(deb)
    with open(os.path.join(fixtures, "SOURCE.md"), "w") as f:
        f.write(f"handSrc.jpg and handDst.jpg: from Debian's `{deb_name}` "
                f"(usr/share/doc/opencv-doc/opencv4/html/), OpenCV's documentation images, under OpenCV's "
                f"BSD licence (3-clause; Debian's copyright file of opencv-doc). mediapipe_python.json: "
                f"MediaPipe {MEDIAPIPE.split('==')[1]}'s Python solution on them, "
                f"`Hands(static_image_mode=True, max_num_hands=1, min_detection_confidence=0.5)`, "
                f"written by scripts/models/convert_mediapipe_hands.py.\n")

    card = {
        "format": "pointpolicy-model-card", "version": 1, "name": "mediapipe_hands",
        "what": "MediaPipe Hands: the palm detector (192x192x3 -> 2016 anchors x 18 box values, "
                "2016 scores) and the hand-landmark model (224x224x3 -> 21 x 3 landmarks, presence, "
                "handedness, 21 x 3 world landmarks), both *_full",
        "source": {"package": MEDIAPIPE, "index": "PyPI",
                   "files": {n: f"mediapipe/modules/{d}/{n}.tflite" for n, (d, _) in MODELS.items()}},
        "licence": "Apache-2.0 (MediaPipe's models, as the wheel ships them)",
        "conversion": {"tool": TF[:3], "opset": 17, "command": "python3 scripts/models/convert_mediapipe_hands.py --work DIR",
                       "max_abs_difference_to_tflite": worst},
        "files": {os.path.basename(p): sha256(p) for p in
                  [os.path.join(out, f"{n}.onnx") for n in MODELS] + [os.path.join(out, "parity.npz")]},
        "tflite_sha256": {n: sha256(f"{modules}/{d}/{n}.tflite") for n, (d, _) in MODELS.items()},
    }
    with open(os.path.join(out, "mediapipe_hands.card.json"), "w") as f:
        json.dump(card, f, indent=2)
    print(said)


if __name__ == "__main__":
    main()
