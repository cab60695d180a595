#!/usr/bin/env bash
# Install what mirrorlidar needs on a fresh Debian machine: system libraries (only those that
# are missing, via apt-get) and a Python virtual environment in .venv with the project in it.
# Safe to run again: it does nothing when everything is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

# Shared libraries that the binary wheels load (Open3D: libusb, GL, gomp; WeasyPrint: pango;
# PyVista/VTK off-screen: X libraries and Xvfb), pdftotext for the report tests and Chromium,
# whose headless mode loads report.html and screenshots its 3-D view in the report tests.
DEB_PACKAGES=(libusb-1.0-0 libgl1 libegl1 libgomp1 libxrender1 libxext6 libx11-6 libxi6 libxkbcommon0
              libpango-1.0-0 libpangoft2-1.0-0 libharfbuzz-subset0 libglib2.0-0 fonts-dejavu-core
              xvfb xauth poppler-utils chromium)
missing=()
for pkg in "${DEB_PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
PY=${PYTHON:-}
if [ -z "$PY" ]; then
  for cand in python3.11 python3; do command -v "$cand" >/dev/null 2>&1 && { PY=$cand; break; }; done
fi
[ -n "$PY" ] || missing+=(python3 python3-venv)
if [ -n "$PY" ] && ! "$PY" -c "import ensurepip, venv" >/dev/null 2>&1; then missing+=(python3-venv); fi
if [ ${#missing[@]} -gt 0 ]; then
  echo "bootstrap: installing Debian packages: ${missing[*]}"
  SUDO=""; [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
[ -n "$PY" ] || PY=python3

STAMP=.venv/.installed
if [ ! -x .venv/bin/python ]; then
  echo "bootstrap: creating .venv with $PY"
  "$PY" -m venv .venv
fi
if [ ! -f "$STAMP" ] || [ pyproject.toml -nt "$STAMP" ]; then
  echo "bootstrap: installing mirrorlidar and its dependencies into .venv"
  .venv/bin/python -m pip install -q --upgrade pip
  # setuptools prints an informational "Editable installation" notice for every editable
  # install (the repository's folders shadow the package on purpose here); it is no warning
  # about this project's packaging, so it is filtered by its exact text.
  PYTHONWARNINGS="ignore:Editable installation" .venv/bin/python -m pip install -q -e '.[dev,distributed]'
  touch "$STAMP"
fi
.venv/bin/python -c "import open3d, gtsam, kiss_icp, toolkit" >/dev/null
