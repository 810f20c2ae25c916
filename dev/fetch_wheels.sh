#!/usr/bin/env bash
# Download the wheels the rented GPU image lacks (mujoco and mujoco-mjx with their
# needs, for its Python 3.12) into .whl/, which git ignores (.git/info/exclude).
# There: pip install --no-index --no-deps --target /tmp/site .whl/*.whl, then
# PYTHONPATH=/tmp/site (dev/gpu_job.sh expects that).
set -e
cd "$(dirname "$0")/.."
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
plat="--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64"
plat="$plat --platform manylinux_2_17_x86_64 --platform manylinux2014_x86_64"
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 \
  --implementation cp $plat -d .whl \
  mujoco==4.0.1 mujoco-core==4.0.1 mujoco-studio==4.0.1 mujoco-mjx==3.17.0 \
  glfw pyopengl trimesh
ls .whl
