#!/usr/bin/env bash
# Makes a Python virtual environment with PyTorch for `gasflow bench fewshot --pytorch`:
#   operators/fewshot/bench/install-pytorch.sh [DIR]      # default DIR: .venv-pytorch
#   gasflow bench fewshot --pytorch DIR/bin/python
# torch 2.15.0 from PyPI (the version the reference figures used). PyPI's Linux wheel
# brings NVIDIA's CUDA libraries with it: about 5.4 GB on disk, even though the benchmark runs
# on the CPU. Only the benchmark needs it; the tests and the pipeline never do.
set -euo pipefail
dir="${1:-.venv-pytorch}"
python3 -m venv "$dir"
"$dir/bin/pip" install --quiet --upgrade pip
"$dir/bin/pip" install --quiet "torch==2.15.0"
"$dir/bin/python" -c 'import torch; print("torch", torch.__version__, "in", __import__("sys").prefix)'
