#!/usr/bin/env bash
# A separate virtual environment with LeRobot 0.4.4 beside cotrainctl, for
# bench/bench_lerobot.py (LeRobot's DiffusionPolicy and cotrainctl in one process). Idempotent:
# a second run checks and installs nothing new.
#
# LeRobot 0.4.4 asks for torch < 2.11 and torchvision < 0.26; its diffusion policy runs on newer
# ones, so the environment gets a matching torch/torchvision pair of our choosing, LeRobot
# without its dependencies, only what its diffusion policy and training step import, and
# cotrainctl in editable mode. A constraints file keeps pip from ever replacing that torch.
#
#   LEROBOT_VENV=../lerobot-venv     where the environment goes (default: beside the checkout)
#   TORCH_SPEC="torch==2.14.1 torchvision==0.29.1"
#                                    the torch/torchvision pair (a matching pair: torchvision's
#                                    compiled operators must load beside that torch)
#   PYTHON=python3                   interpreter for the environment
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
REPO="$(pwd)"

PYTHON="${PYTHON:-python3}"
VENV="${LEROBOT_VENV:-$REPO/../lerobot-venv}"
# x86_64: the pair the bench was measured with; elsewhere a pair inside LeRobot's own pins
if [ "$(uname -m)" = x86_64 ]; then
    DEFAULT_TORCH="torch==2.14.1 torchvision==0.29.1"
else
    DEFAULT_TORCH="torch==2.9.1 torchvision==0.24.1"
fi
TORCH_SPEC="${TORCH_SPEC:-$DEFAULT_TORCH}"

# what LeRobot's diffusion policy, its processors and lerobot_train.update_policy import, with
# LeRobot 0.4.4's own version ranges
LEROBOT_DEPS=(
    "diffusers>=0.27.2,<0.36.0" "einops>=0.8.0,<0.9.0" "draccus==0.10.0"
    "huggingface-hub>=0.34.2,<0.36.0" "safetensors>=0.4" "packaging>=24.2,<26.0"
    "termcolor>=2.4.0,<4.0.0" "datasets>=4.0.0,<5.0.0" "accelerate>=1.10.0,<2.0.0"
    "imageio>=2.34.0,<3.0.0" "pyserial>=3.5,<4.0" "deepdiff>=7.0.1,<9.0.0"
    "av>=15.0.0,<16.0.0" "gymnasium>=1.1.1,<2.0.0"
)

[ -x "$VENV/bin/python" ] || "$PYTHON" -m venv "$VENV"
VENV="$(cd "$VENV" && pwd)"
PIP=("$VENV/bin/python" -m pip install -q)

# the pinned torch pair, then a constraints file that holds it (and LeRobot's hub-side pins)
# shellcheck disable=SC2086
"${PIP[@]}" $TORCH_SPEC
{
    for spec in $TORCH_SPEC; do echo "$spec"; done
    echo "diffusers>=0.27.2,<0.36.0"
    echo "huggingface-hub>=0.34.2,<0.36.0"
} >"$VENV/constraints.txt"

"${PIP[@]}" --no-deps "lerobot==0.4.4"
"${PIP[@]}" -c "$VENV/constraints.txt" "${LEROBOT_DEPS[@]}"
"${PIP[@]}" -c "$VENV/constraints.txt" -e "$REPO"
# to run tests/bench/test_bench_lerobot.py in this environment
"${PIP[@]}" -c "$VENV/constraints.txt" "pytest>=8"

# prove it: torch is the pinned one, torchvision's operators load, both projects import
"$VENV/bin/python" - "$TORCH_SPEC" <<'EOF'
import sys
from importlib import metadata

wanted = dict(spec.split("==") for spec in sys.argv[1].split())
for name, version in wanted.items():
    have = metadata.version(name)
    if have.split("+")[0] != version:
        sys.exit(f"lerobot-venv.sh: {name} is {have}, expected {version}")
import torchvision.ops  # noqa: E402  (fails when torchvision does not match torch)
import cotrainctl  # noqa: E402, F401
import lerobot.policies.diffusion.modeling_diffusion  # noqa: E402, F401
import lerobot.scripts.lerobot_train  # noqa: E402, F401

print("lerobot-venv ready:", ", ".join(f"{n} {metadata.version(n)}" for n in
      ("lerobot", "torch", "torchvision", "diffusers", "cotrainctl")))
EOF
echo "run: $VENV/bin/python bench/bench_lerobot.py"
