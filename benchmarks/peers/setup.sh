#!/usr/bin/env bash
# Make the peers' own virtual environments (never pgjax dependencies):
#   .venv-sb3    Stable-Baselines3 on PyTorch (CPU build 2.13.0), plus this repository
#                (editable) for tests/test_gym.py's SB3-on-pgjax.gym.to_gymnasium check
#   .venv-rejax  rejax 0.1.3, which needs gymnax below 1.0 (old five-value step)
#   .venv-evosax evosax 0.3.2 with gymnax 1.0.1 (which pulls gymnasium 1.3, so not pgjax's venv)
#   .venv-cma    pycma (cma 4.5.0) with numpy, for benchmarks/blackbox.py
#   .venv-purejaxrl  PureJaxRL's ppo.py and ppo_rnn.py (no package: its ppo.py, ppo_rnn.py
#                and wrappers.py are copied into .purejaxrl/ from a copy of the
#                luchris429/purejaxrl repository at commit 31756b19, named by PUREJAXRL_SRC:
#                a checkout or a git directory),
#                on pgjax's locked jax, flax, optax and brax, with gymnax 0.0.9, distrax
#                0.1.9 and navix 0.7.4 (its wrappers.py imports brax and navix)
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
python3 -m venv "$here/.venv-purejaxrl"
# pgjax's locked versions of what PureJaxRL shares with it
"$here/.venv-purejaxrl/bin/pip" install -q -c "$here/../../constraints.txt" jax jaxlib flax \
    optax brax "gymnax==0.0.9" "distrax==0.1.9" "navix==0.7.4"  # wrappers.py imports navix too
purejaxrl_rev=31756b197773a52db763fdbe6d635e4b46522a73
if [ -n "${PUREJAXRL_SRC:-}" ]; then
    mkdir -p "$here/.purejaxrl"
    for f in ppo.py ppo_rnn.py wrappers.py; do
        if [ -d "$PUREJAXRL_SRC/purejaxrl" ]; then  # a checkout
            cp "$PUREJAXRL_SRC/purejaxrl/$f" "$here/.purejaxrl/$f"
        else  # a git directory
            git --git-dir "$PUREJAXRL_SRC" show "$purejaxrl_rev:purejaxrl/$f" > "$here/.purejaxrl/$f"
        fi
    done
else
    echo "PUREJAXRL_SRC is not set: the PureJaxRL rows of benchmarks/cartpole_ppo.py and" \
         "benchmarks/recurrent_ppo.py stay unavailable (set it to a copy of" \
         "luchris429/purejaxrl and run this again)"
fi
echo "peer environments ready in $here"
