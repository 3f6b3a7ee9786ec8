#!/usr/bin/env bash
# The packages the GPU machine lacks, put in one folder that travels with the device call (run
# HERE, where PyPI is reachable; the GPU machine reaches no registry).
#
# That machine's python3 (3.12) has a CUDA torch, torchvision, numpy, scipy, opencv, pyyaml,
# tqdm, matplotlib and tensorboard, but not trimesh, pycocotools or pybullet. The first two come
# as cp312 wheels. pybullet has no Linux wheel for 3.12 on PyPI, and its sdist is 80 MB (the
# device call carries 64 MiB in all), nearly all of it pybullet_data: the sdist is repacked with
# the source and only the five meshes uni6d.synth.objects reads (duck, mug, jenga brick, bunny,
# prism, with their materials and textures). gpu_check.sh's install stage builds it there with
# --no-build-isolation (setuptools is there; pybullet's setup.py compiles 2 x nproc files at once).
#
#   bash benchmarks/gpu/prepare_wheels.sh [DIR]        # default .whl (add /.whl/ to .git/info/exclude)
#
# then give the device call carry [".whl"] (gpu_check.sh's WHEELS default).
set -euo pipefail
cd "$(dirname "$0")/../.."
DIR=${1:-.whl}
PYBULLET=${PYBULLET:-3.2.7}
mkdir -p "$DIR"
TMP=$(mktemp -d)
trap 'rm -rf "$TMP"' EXIT
platforms=(--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64
    --platform manylinux2014_x86_64 --platform manylinux1_x86_64)
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    "${platforms[@]}" -d "$DIR" "trimesh==${TRIMESH:-5.2.5}" "pycocotools==${PYCOCOTOOLS:-2.0.11}"
python3 -m pip download -q --no-deps --no-binary=:all: -d "$TMP" "pybullet==$PYBULLET"
tar -xzf "$TMP/pybullet-$PYBULLET.tar.gz" -C "$TMP"
src=$TMP/pybullet-$PYBULLET
data=$src/examples/pybullet/gym/pybullet_data
keep=$TMP/keep
mkdir -p "$keep"
# the meshes uni6d.synth.objects reads, with what trimesh loads beside them (materials, textures)
for f in __init__.py duck.obj duck.mtl duckCM.png objects/mug.obj bunny.obj jenga/jenga.obj jenga/jenga.mtl \
    jenga/jenga.png toys/prism.obj toys/prism.mtl; do
    [ -f "$data/$f" ] || continue
    mkdir -p "$keep/$(dirname "$f")"
    cp "$data/$f" "$keep/$f"
done
rm -rf "$data" "$src/examples/pybullet/gym/pybullet_envs" "$src/examples/pybullet/gym/pybullet_robots" \
    "$src/examples/pybullet/gym/pybullet_examples"
mv "$keep" "$data"
# setup.py lists the packages it finds; pybullet_utils stays (it is small and imported by nothing here)
tar -czf "$DIR/pybullet-$PYBULLET.tar.gz" -C "$TMP" "pybullet-$PYBULLET"
du -sh "$DIR"/*
echo "total $(du -sm "$DIR" | cut -f1) MiB in $DIR (the device call carries at most 64 MiB with the tree)"
