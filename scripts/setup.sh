#!/usr/bin/env bash
# One-time set-up on a fresh machine: the system libraries the wheels need, then
# a virtual environment with the package and its test tools.  Idempotent.
set -euo pipefail
VENV=${VENV:-.venv}
PYTHON=${PYTHON:-python3}

# Open3D's wheel links libusb and libgomp; OpenCV headless needs nothing more.
need=()
for lib in libusb-1.0.so.0:libusb-1.0-0 libgomp.so.1:libgomp1; do
  so=${lib%%:*}; pkg=${lib##*:}
  ldconfig -p | grep -q "$so" || need+=("$pkg")
done
if [ ${#need[@]} -gt 0 ]; then
  echo "setup: installing system packages: ${need[*]}"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null
fi

if [ ! -x "$VENV/bin/python" ]; then
  "$PYTHON" -m venv "$VENV"
fi
"$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null 2>&1 || true
"$VENV/bin/python" -m pip install -q -e ".[dev,train]" 2>&1 | grep -v "^WARNING: Location" || true
"$VENV/bin/python" -c "import orbitsight, open3d, cv2, trimesh, pycocotools" \
  || { echo "setup: the environment does not import; see the pip output above" >&2; exit 1; }
touch "$VENV/.installed"
