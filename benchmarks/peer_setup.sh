#!/usr/bin/env bash
# The peer's own environment for benchmarks/peer_dreamerv3.py: a virtual environment with the
# official DreamerV3's requirements for a CPU, built from a checkout the user gives (nothing of the
# peer is copied into this repository).
#
#   bash benchmarks/peer_setup.sh CHECKOUT VENV [PYTHON]
#
# CHECKOUT: a clone of https://github.com/danijar/dreamerv3 (measured at commit e3f0224).
# VENV:     the folder of the new virtual environment (created; an existing one is reused).
# PYTHON:   the interpreter to build it with (default python3.11).
#
# The peer's requirements.txt pins jax[cuda12]==0.4.33 and numpy<2 and lists Atari, video and
# CUDA packages a CPU run of a DMC task does not import; this installs jax and jaxlib 0.4.33 for
# the CPU, numpy<2, every other requirement, and dm_control (its DMC suite) at whatever version
# pip finds that works with numpy 1.x. The peer pins no versions for most of its packages, so
# a later build may resolve other versions: the script prints what it installed into
# VENV/peer_freeze.txt.
set -euo pipefail
checkout=${1:?usage: peer_setup.sh CHECKOUT VENV [PYTHON]}
venv=${2:?usage: peer_setup.sh CHECKOUT VENV [PYTHON]}
python=${3:-python3.11}
[ -f "$checkout/dreamerv3/main.py" ] || { echo "peer_setup.sh: $checkout has no dreamerv3/main.py" >&2; exit 2; }
[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
pip=("$venv/bin/python" -m pip install -q --disable-pip-version-check)
"${pip[@]}" --upgrade pip wheel
# the CPU build of the peer's JAX, and numpy 1.x as its requirements ask
"${pip[@]}" "jax==0.4.33" "jaxlib==0.4.33" "numpy<2"
# its requirements, less the Atari (ale_py, autorom), video (av) and CUDA ones and jax[cuda12]
skip='^(ale_py|autorom|av|nvidia-cuda-nvcc-cu12|jax\[cuda12\])'
mapfile -t reqs < <(sed -e 's/#.*//' -e 's/[[:space:]]*$//' "$checkout/requirements.txt" \
  | grep -v '^$' | grep -Ev "$skip")
"${pip[@]}" "numpy<2" "jax==0.4.33" "jaxlib==0.4.33" "${reqs[@]}" \
  dm_control ruamel.yaml
"$venv/bin/python" -m pip freeze > "$venv/peer_freeze.txt"
( cd "$checkout" && MUJOCO_GL=${MUJOCO_GL:-egl} "$venv/bin/python" - <<'PY'
import sys
sys.path.insert(0, ".")
import jax, numpy, dm_control, mujoco
import dreamerv3, embodied  # noqa: F401  (the peer's packages import)
print("peer venv ok: jax", jax.__version__, "numpy", numpy.__version__, "mujoco", mujoco.__version__,
      "devices", jax.devices())
PY
)
