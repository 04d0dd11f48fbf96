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
# LeRobot decodes the camera streams of a dataset (LeRobotDataset) with torchcodec; without it
# it falls back to torchvision's VideoReader, which torchvision 0.29 no longer has. torchcodec
# links the system's FFmpeg shared libraries (libavcodec, libavformat, libavutil, libavdevice,
# libavfilter, libswscale, libswresample; FFmpeg 4 to 8): run as root on Debian or Ubuntu, the
# script installs them (apt-get install ffmpeg); otherwise it says what to install and stops
# before anything is written. pip's note that LeRobot asks for torchcodec < 0.11 is expected
# like the torch one: torchcodec 1.0.0 loads beside torch 2.14.1, and the final
# self-check decodes a video with it, so a decoder that does not load fails this script.
#
#   LEROBOT_VENV=../lerobot-venv     where the environment goes (default: beside the checkout)
#   TORCH_SPEC="torch==2.14.1 torchvision==0.29.1"
#                                    the torch/torchvision pair (a matching pair: torchvision's
#                                    compiled operators must load beside that torch)
#   TORCHCODEC_SPEC="torchcodec==1.0.0"
#                                    the video decoder built for that torch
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
if [ "$(uname -m)" = x86_64 ]; then
    DEFAULT_TORCHCODEC="torchcodec==1.0.0"
else
    DEFAULT_TORCHCODEC="torchcodec==0.9.1"  # torchcodec's table pairs 0.9 with torch 2.9
fi
TORCHCODEC_SPEC="${TORCHCODEC_SPEC:-$DEFAULT_TORCHCODEC}"

# the FFmpeg shared libraries torchcodec loads, one of each (any FFmpeg 4 to 8)
FFMPEG_LIBS=(avutil avcodec avformat avdevice avfilter swscale swresample)
missing_ffmpeg_libs() {
    local lib known
    known="$(ldconfig -p 2>/dev/null || true)"
    for lib in "${FFMPEG_LIBS[@]}"; do
        grep -q "lib$lib\.so\.[0-9]" <<<"$known" || printf 'lib%s ' "$lib"
    done
}
missing="$(missing_ffmpeg_libs)"
if [ -n "$missing" ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "lerobot-venv.sh: installing FFmpeg's shared libraries for torchcodec" \
             "(missing: ${missing% })"
        export DEBIAN_FRONTEND=noninteractive
        apt-get install -y -q --no-install-recommends ffmpeg >/dev/null ||
            { apt-get update -q >/dev/null &&
              apt-get install -y -q --no-install-recommends ffmpeg >/dev/null; } || true
        missing="$(missing_ffmpeg_libs)"
    fi
    if [ -n "$missing" ]; then
        cat >&2 <<MSG
lerobot-venv.sh: torchcodec, LeRobot's video decoder, needs FFmpeg's shared libraries
(FFmpeg 4 to 8); not found: ${missing% }
Install them, then run this script again:
  Debian/Ubuntu:  sudo apt-get install --no-install-recommends ffmpeg
                  (or on Debian 12 just the libraries: libavcodec59 libavformat59 libavutil57
                   libavdevice59 libavfilter8 libswscale6 libswresample4)
  elsewhere:      FFmpeg's shared libraries from the system's package manager
                  (dnf install ffmpeg-free-libs, brew install ffmpeg, ...)
MSG
        exit 1
    fi
fi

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
# LeRobot's video decoder, built for the pinned torch (it declares no torch requirement; the
# constraints file holds torch all the same)
"${PIP[@]}" -c "$VENV/constraints.txt" "$TORCHCODEC_SPEC"
# to run tests/bench/test_bench_lerobot.py and tests/data/test_lerobot_decode.py here
"${PIP[@]}" -c "$VENV/constraints.txt" "pytest>=8"

# prove it: torch is the pinned one, torchvision's operators load, both projects import, and
# torchcodec decodes a small video made here, directly and through LeRobot's decoding function
"$VENV/bin/python" - "$TORCH_SPEC $TORCHCODEC_SPEC" <<'EOF'
import sys
import tempfile
from importlib import metadata
from pathlib import Path

wanted = dict(spec.split("==") for spec in sys.argv[1].split())
for name, version in wanted.items():
    have = metadata.version(name)
    if have.split("+")[0] != version:
        sys.exit(f"lerobot-venv.sh: {name} is {have}, expected {version}")
import torchvision.ops  # noqa: E402  (fails when torchvision does not match torch)
import cotrainctl  # noqa: E402, F401
import lerobot.policies.diffusion.modeling_diffusion  # noqa: E402, F401
import lerobot.scripts.lerobot_train  # noqa: E402, F401

try:
    from torchcodec.decoders import VideoDecoder
except Exception as exc:  # FFmpeg's libraries or the torch build do not fit this torchcodec
    sys.exit(f"lerobot-venv.sh: torchcodec does not load: {exc}")
import av  # noqa: E402
import numpy as np  # noqa: E402
from lerobot.datasets.video_utils import decode_video_frames, get_safe_default_codec  # noqa: E402

if get_safe_default_codec() != "torchcodec":
    sys.exit("lerobot-venv.sh: LeRobot does not pick torchcodec as its video decoder")
with tempfile.TemporaryDirectory() as tmp:
    video = Path(tmp) / "check.mp4"
    frames = np.zeros((4, 32, 48, 3), np.uint8)
    frames[..., 0] = np.linspace(0, 255, 48).astype(np.uint8)[None, None, :]
    frames[..., 1] = (np.arange(4) * 60).astype(np.uint8)[:, None, None]
    with av.open(str(video), mode="w") as container:
        stream = container.add_stream("libx264", rate=10, options={"crf": "8"})
        stream.height, stream.width, stream.pix_fmt = 32, 48, "yuv444p"
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    decoded = VideoDecoder(str(video))[2].numpy().transpose(1, 2, 0)  # CHW uint8 → HWC
    error = np.abs(decoded.astype(float) - frames[2]).mean()
    if decoded.shape != (32, 48, 3) or error > 8:
        sys.exit(f"lerobot-venv.sh: torchcodec decoded a wrong frame (shape {decoded.shape}, "
                 f"mean error {error:.1f} grey levels)")
    lerobot_frame = decode_video_frames(video, [0.2], 1e-4, backend="torchcodec")
    if tuple(lerobot_frame.shape[-3:]) != (3, 32, 48):
        sys.exit(f"lerobot-venv.sh: LeRobot decoded a frame of shape {tuple(lerobot_frame.shape)}")

print("lerobot-venv ready:", ", ".join(f"{n} {metadata.version(n)}" for n in
      ("lerobot", "torch", "torchvision", "torchcodec", "diffusers", "cotrainctl")))
EOF
echo "run: $VENV/bin/python bench/bench_lerobot.py"
