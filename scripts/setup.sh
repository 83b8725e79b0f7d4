#!/usr/bin/env bash
# Idempotent set-up of everything groundcam needs on a fresh Debian 12 machine:
#   - Debian packages: OpenCV 4.6 development files, clang/libclang (the `opencv` crate's
#     binding generator), pkg-config, socat (pty pairs for serial tests), DejaVu fonts (text
#     in PNG plots), python3-venv;
#   - the Rust toolchain (rustup's stable) with rustfmt and clippy, if cargo is missing;
#   - a Python venv in .venv with pymavlink, the independent MAVLink peer of the interop tests.
# Safe to run again: it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."

as_root() { if [ "$(id -u)" -eq 0 ]; then "$@"; else sudo "$@"; fi; }

pkgs=(libopencv-dev clang libclang-dev pkg-config socat fonts-dejavu-core ca-certificates curl)
python3 -m venv --help >/dev/null 2>&1 || pkgs+=(python3-venv)
missing=()
for p in "${pkgs[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing Debian packages: ${missing[*]}"
  as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

if ! command -v cargo >/dev/null 2>&1; then
  if [ -x "$HOME/.cargo/bin/cargo" ]; then
    export PATH="$HOME/.cargo/bin:$PATH"
  else
    echo "setup: installing the Rust toolchain with rustup"
    curl --proto '=https' --tlsv1.2 -sSf https://sh.rustup.rs | sh -s -- -y --profile minimal
    export PATH="$HOME/.cargo/bin:$PATH"
  fi
fi
if command -v rustup >/dev/null 2>&1; then
  cargo fmt --version >/dev/null 2>&1 || rustup component add rustfmt
  cargo clippy --version >/dev/null 2>&1 || rustup component add clippy
fi

if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "import pymavlink" 2>/dev/null; then
  echo "setup: creating .venv with pymavlink"
  python3 -m venv .venv
  .venv/bin/pip install -q "pymavlink==2.4.50"
fi
echo "setup: ok ($(cargo --version), $(pkg-config --modversion opencv4 2>/dev/null || echo 'opencv4 ?'), pymavlink $(.venv/bin/python -c 'import pymavlink; print(pymavlink.__version__)' 2>/dev/null || echo '?'))"
