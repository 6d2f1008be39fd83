# The venv of check.txt: the peer (a checkout in ./dreamerv3) with jax 0.10.2, its other
# requirements as benchmarks/peer_setup.sh installs them but numpy unpinned (jax 0.10 needs
# numpy 2). Paths as on the day (/work/peer).
set -e
python3.11 -m venv /work/peer/venv010
p="/work/peer/venv010/bin/python -m pip install -q --disable-pip-version-check"
$p --upgrade pip wheel
reqs=$(sed -e 's/#.*//' -e 's/[[:space:]]*$//' dreamerv3/requirements.txt | grep -v '^$' | grep -Ev '^(ale_py|autorom|av|nvidia-cuda-nvcc-cu12|jax\[cuda12\]|numpy)')
$p "jax==0.10.2" "jaxlib==0.10.2" $reqs dm_control ruamel.yaml
/work/peer/venv010/bin/python -m pip freeze > /work/peer/venv010/peer_freeze.txt
echo SETUP_DONE
