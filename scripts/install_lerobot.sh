#!/usr/bin/env bash
# Install LeRobot's dataset code into .venv beside the pinned CPU torch (torch==2.13.0), for
# `armpipe export lerobot` and its test. Safe to run again.
#
# Why not `pip install lerobot`: lerobot 0.4.4 (the newest release for Python 3.11) declares torch<2.11 and
# torchvision<0.26, so pip would replace the CPU torch with a CUDA build. Its dataset code runs fine on torch 2.13;
# so lerobot, torchvision and torchcodec go in with --no-deps, plus the few packages the dataset code imports.
# - torchvision 0.28.0: imported by lerobot.datasets (transforms); PyPI's wheel is a CUDA build whose C extension
#   cannot load beside the CPU torch (pipeline/exporters/lerobot.py explains how it is still imported).
# - torchcodec 0.13.0 (built for torch 2.13; 1.0.0 does not load here): LeRobot's video decoder. The "pyav"
#   backend needs torchvision.io.VideoReader, which torchvision 0.28 no longer has. torchcodec uses the system
#   FFmpeg libraries (Debian 12: FFmpeg 5.1), installed here with apt-get when missing.
# - encoding (writing the mp4 files) goes through PyAV (av<16, as lerobot pins), which bundles its own FFmpeg.
set -euo pipefail
cd "$(dirname "$0")/.."
PIP=.venv/bin/pip
if ! ldconfig -p | grep 'libavcodec\.so\.59' >/dev/null; then
  if command -v apt-get >/dev/null && [ "$(id -u)" = 0 ]; then
    apt-get update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
      libavcodec59 libavformat59 libavutil57 libswscale6 libswresample4 libavdevice59 libavfilter8 >/dev/null
  else
    echo "install_lerobot.sh: FFmpeg 5 libraries missing (libavcodec59 ...); LeRobot's video decoding will fail" >&2
  fi
fi
# the versions tested with, and everything they share with armpipe at constraints.txt's pins
"$PIP" install -q -c constraints.txt "av==15.1.0" "datasets==4.8.5" "huggingface-hub==0.35.3" "accelerate==1.16.0"
"$PIP" install -q --no-deps "lerobot==0.4.4" "torchvision==0.28.0" "torchcodec==0.13.0"
.venv/bin/python -c "import torch; assert torch.__version__.startswith('2.13.0'), torch.__version__"
