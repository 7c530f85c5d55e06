"""Training, export and offline evaluation of the Point Policy network (BAKU with point inputs)
on the datasets `pp-demos` writes. Runs with Debian's python3 and its PyTorch (CPU)."""
