#!/usr/bin/env bash
# The workbench's two commands, each doing its own set-up first:
#
#   ./tasks.sh demo    the main job: the flagship comparison (cases/punch_2d.toml, DEM, FEM, report)
#   ./tasks.sh test    the test suite (fast default run; extra arguments go to pytest)
#   ./tasks.sh setup   only the set-up
#
# Set-up, done when needed and skipped when already done: the Debian system libraries that
# gmsh and VTK need (apt-get, as root or through sudo), a virtual environment in .venv
# (DEMFEM_VENV to put it elsewhere) and the package installed into it with its test extras.
set -euo pipefail
cd "$(dirname "$0")"

VENV=${DEMFEM_VENV:-.venv}
PYTHON=${PYTHON:-python3}
# What the gmsh wheel (libGLU, X libraries), numba's threading layer (libgomp) and VTK's
# off-screen rendering (libEGL with Mesa) need on a fresh Debian; see docs/install.md.
SYSTEM_LIBRARIES="libgl1 libglu1-mesa libxcursor1 libxft2 libxinerama1 libgomp1 libegl1"
# numba's on-disk cache: beside the checkout, so read-only installs and CI work alike.
export NUMBA_CACHE_DIR=${NUMBA_CACHE_DIR:-$PWD/.numba_cache}

apt_install() {
  local sudo=""
  if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
  echo "tasks.sh: installing Debian packages: $*"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "$@"
}

system_setup() {
  if ! command -v dpkg-query >/dev/null 2>&1; then
    echo "tasks.sh: not a Debian system; make sure these libraries (or your system's equivalents) are installed: $SYSTEM_LIBRARIES"
    return
  fi
  local missing=() package
  for package in $SYSTEM_LIBRARIES; do
    dpkg-query -W -f='${Status}' "$package" 2>/dev/null | grep -q "install ok installed" || missing+=("$package")
  done
  # Debian's own python3 makes virtual environments only with python3-venv.
  if ! "$PYTHON" -c "import ensurepip, venv" >/dev/null 2>&1; then missing+=("python3-venv"); fi
  if [ ${#missing[@]} -gt 0 ]; then apt_install "${missing[@]}"; fi
}

python_setup() {
  if [ ! -x "$VENV/bin/python" ]; then
    echo "tasks.sh: creating the virtual environment $VENV"
    "$PYTHON" -m venv "$VENV"
  fi
  local stamp="$VENV/.demfem-installed"
  if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ] || [ constraints.txt -nt "$stamp" ]; then
    echo "tasks.sh: installing the workbench and its dependencies into $VENV (about a minute the first time)"
    # constraints.txt pins the versions the suite was run with (pip freeze of a tested venv).
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[test]'
    touch "$stamp"
  fi
}

# Compile the numba kernels into NUMBA_CACHE_DIR once (dem/_kernels/warm.py, about a
# minute from an empty cache), so the first run loads them instead of compiling them;
# redone when a kernel source is newer than the stamp.
warm_kernels() {
  local stamp="$NUMBA_CACHE_DIR/.demfem-warm"
  if [ ! -f "$stamp" ] || [ -n "$(find dem -name '*.py' -newer "$stamp" -print -quit)" ]; then
    echo "tasks.sh: compiling the numba kernels into $NUMBA_CACHE_DIR (about a minute the first time)"
    "$VENV/bin/python" -m dem._kernels.warm
    mkdir -p "$NUMBA_CACHE_DIR" && touch "$stamp"
  fi
}

setup() {
  system_setup
  python_setup
  warm_kernels
}

task=${1:-}
shift || true
case "$task" in
  setup) setup ;;
  demo) setup; exec "$VENV/bin/demfem" compare punch_2d --out runs/punch_2d --force --report "$@" ;;
  test) setup; exec "$VENV/bin/python" -m pytest "$@" ;;
  *) echo "usage: ./tasks.sh demo | test [pytest arguments] | setup" >&2; exit 2 ;;
esac
