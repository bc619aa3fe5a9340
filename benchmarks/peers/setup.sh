#!/usr/bin/env bash
# Make the peers' own virtual environments (never pgjax dependencies):
#   .venv-sb3    Stable-Baselines3 on PyTorch (CPU build 2.13.0), plus this repository
#                (editable) for tests/test_gym.py's SB3-on-pgjax.gym.to_gymnasium check
#   .venv-rejax  rejax 0.1.3, which needs gymnax below 1.0 (old five-value step)
#   .venv-evosax evosax 0.3.2 with gymnax 1.0.1 (which pulls gymnasium 1.3, so not pgjax's venv)
#   .venv-cma    pycma (cma 4.5.0) with numpy, for benchmarks/blackbox.py
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
python3 -m venv "$here/.venv-sb3"
"$here/.venv-sb3/bin/pip" install -q torch==2.13.0 "stable-baselines3>=2.3,<3" "gymnasium>=1.0,<2"
"$here/.venv-sb3/bin/pip" install -q -e "$here/../.."
python3 -m venv "$here/.venv-rejax"
"$here/.venv-rejax/bin/pip" install -q "rejax==0.1.3" "gymnax<1.0"
python3 -m venv "$here/.venv-evosax"
# gymnax 1.0.1 imports six (its MNIST loader) without declaring it
"$here/.venv-evosax/bin/pip" install -q "evosax==0.3.2" "gymnax==1.0.1" "six==1.17.0"
python3 -m venv "$here/.venv-cma"
"$here/.venv-cma/bin/pip" install -q "cma==4.5.0" numpy
echo "peer environments ready in $here"
