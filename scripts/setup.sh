#!/usr/bin/env bash
# Creates .venv and installs Fortezza with everything it needs, on a fresh Debian
# machine with Python >= 3.11. Safe to run again: it only does what is missing.
#   scripts/setup.sh          runtime
#   scripts/setup.sh --test   plus test tools, Chromium and PostgreSQL (where root)
set -euo pipefail
cd "$(dirname "$0")/.."
WANT_TEST=0; [[ "${1:-}" == "--test" ]] && WANT_TEST=1
VENV=.venv
say() { printf '\033[1m[setup]\033[0m %s\n' "$*" >&2; }
SUDO=""; if [[ $(id -u) -ne 0 ]] && command -v sudo >/dev/null && sudo -n true 2>/dev/null; then SUDO="sudo -n"; fi
can_apt() { command -v apt-get >/dev/null && { [[ $(id -u) -eq 0 ]] || [[ -n "$SUDO" ]]; }; }
APT_UPDATED=0
apt_install() {
  can_apt || return 1
  if [[ $APT_UPDATED -eq 0 ]]; then $SUDO apt-get update -qq >/dev/null 2>&1 || true; APT_UPDATED=1; fi
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "$@" >/dev/null
}

# 1. Python >= 3.11
PY=""
for c in python3.11 python3.12 python3.13 python3; do
  if command -v "$c" >/dev/null && "$c" -c 'import sys; sys.exit(sys.version_info < (3, 11))'; then PY=$c; break; fi
done
[[ -n "$PY" ]] || { say "Python >= 3.11 not found; install python3.11"; exit 1; }

# 2. virtual environment (Debian splits venv/ensurepip into python3.X-venv)
if [[ ! -x $VENV/bin/python ]]; then
  if ! "$PY" -m venv "$VENV" 2>/dev/null; then
    rm -rf "$VENV"
    v=$("$PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')
    say "python -m venv failed: installing python$v-venv"
    apt_install "python$v-venv" || apt_install python3-venv || { say "install python$v-venv and retry"; exit 1; }
    "$PY" -m venv "$VENV"
  fi
fi

# 3. packages, pinned by constraints.txt (the lock file)
EXTRAS=""; [[ $WANT_TEST -eq 1 ]] && EXTRAS="[test]"
STAMP="$VENV/.installed$EXTRAS"
if [[ ! -f "$STAMP" || pyproject.toml -nt "$STAMP" || constraints.txt -nt "$STAMP" ]]; then
  say "installing Python packages into $VENV (a few minutes the first time)"
  $VENV/bin/python -m pip install -q --upgrade pip
  $VENV/bin/python -m pip install -q -c constraints.txt -e ".$EXTRAS"
  touch "$STAMP"
fi

# 4. open3d's wheel links libusb-1.0.so.0, which a fresh Debian may lack
o3d_ok() { $VENV/bin/python -c 'import open3d' >/dev/null 2>&1; }
if ! o3d_ok; then
  O3D_ERR=$($VENV/bin/python -c 'import open3d' 2>&1 || true)
  if [[ "$O3D_ERR" == *libusb-1.0* ]]; then
    if apt_install libusb-1.0-0 && o3d_ok; then
      say "installed the system package libusb-1.0-0 (needed by open3d)"
    else
      say "fetching libusb-1.0-0 as a .deb into $VENV/vendor and preloading it (needed by open3d; no root needed)"
      rm -rf "$VENV/vendor" && mkdir -p "$VENV/vendor/deb"
      (cd "$VENV/vendor/deb" && apt-get download libusb-1.0-0 >/dev/null 2>&1) \
        || { say "could not fetch libusb-1.0-0; ask an administrator to install it"; exit 1; }
      dpkg-deb -x "$VENV"/vendor/deb/libusb-1.0-0_*.deb "$VENV/vendor/root"
      LIB=$(find "$PWD/$VENV/vendor/root" -name 'libusb-1.0.so.0*' -type f | head -1)
      [[ -n "$LIB" ]] || { say "libusb-1.0.so.0 not found in the .deb"; exit 1; }
      SITE_PKGS=$($VENV/bin/python -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')
      # a .pth line runs at interpreter start: the library is loaded before open3d asks for it
      echo "import ctypes; ctypes.CDLL('$LIB', mode=ctypes.RTLD_GLOBAL)" > "$SITE_PKGS/fortezza_libusb.pth"
    fi
  fi
  o3d_ok || { say "open3d does not import: $($VENV/bin/python -c 'import open3d' 2>&1 | tail -1)"; exit 1; }
fi

if [[ $WANT_TEST -eq 1 ]]; then
  # 5. a real browser (Debian's chromium) and a real PostgreSQL for the tests
  if ! command -v chromium >/dev/null; then
    if apt_install chromium; then say "installed Debian's chromium for the browser tests"
    else say "chromium not installed and no root: browser tests will skip"; fi
  fi
  if ! ls /usr/lib/postgresql/*/bin/initdb >/dev/null 2>&1; then
    if apt_install postgresql; then say "installed PostgreSQL for the store tests"
    else say "PostgreSQL not installed and no root: PostgreSQL tests will skip"; fi
  fi
  # 6. npm tools for the 3D Tiles tests (CesiumJS, glTF-Validator), pinned by
  #    scripts/node/package-lock.json, into a folder of ours: .venv/node/
  if ! command -v npm >/dev/null; then
    apt_install nodejs npm >/dev/null 2>&1 && say "installed Debian's nodejs and npm for the 3D Tiles tests" || true
  fi
  if command -v npm >/dev/null; then
    NODE_DIR=$VENV/node
    if [[ ! -f $NODE_DIR/.installed || scripts/node/package-lock.json -nt $NODE_DIR/.installed ]]; then
      mkdir -p "$NODE_DIR"
      cp scripts/node/package.json scripts/node/package-lock.json "$NODE_DIR/"
      if (cd "$NODE_DIR" && npm ci --no-audit --no-fund --loglevel=error >/dev/null 2>&1); then
        touch "$NODE_DIR/.installed"; say "installed cesium and gltf-validator into $NODE_DIR"
      else say "npm ci failed in $NODE_DIR: the 3D Tiles browser and validator tests will skip"; fi
    fi
  else say "npm not found and no root: the 3D Tiles browser and validator tests will skip"; fi
fi
say "ready: $VENV"
