#!/usr/bin/env bash
# Installs the upres Houdini package into DEST:
#   DEST/upres.json              Houdini package file (relocatable: paths are $HOUDINI_PACKAGE_PATH)
#   DEST/python/upres/           the ctypes binding and the Python SOP glue
#   DEST/python/upres/lib/libupres.so
#   DEST/otls/                   the HDA, once built with `hython DEST/tools/make_hda.py`
#   DEST/tools/make_hda.py
# Then point Houdini at it:  export HOUDINI_PACKAGE_DIR=DEST   (see docs/houdini.md).
#
# usage: scripts/install-houdini.sh DEST [--lib PATH/TO/libupres.so]
# Without --lib, builds the library with `cargo build --release` first.
set -euo pipefail
cd "$(dirname "$0")/.."

dest="${1:-}"
if [ -z "$dest" ]; then
    echo "usage: $0 DEST [--lib PATH/TO/libupres.so]" >&2
    exit 64
fi
shift
lib=""
if [ "${1:-}" = "--lib" ]; then
    lib="${2:?--lib needs a path}"
elif [ $# -gt 0 ]; then
    echo "unknown argument: $1" >&2
    exit 64
fi
if [ -z "$lib" ]; then
    export PATH="$HOME/.cargo/bin:$PATH"
    cargo build --release --lib
    lib="${CARGO_TARGET_DIR:-target}/release/libupres.so"
fi
if [ ! -f "$lib" ]; then
    echo "no library at $lib" >&2
    exit 66
fi

mkdir -p "$dest/python/upres/lib" "$dest/otls" "$dest/tools"
cp houdini_scripts/upres.json "$dest/"
cp houdini_scripts/python/upres/*.py "$dest/python/upres/"
cp houdini_scripts/tools/make_hda.py "$dest/tools/"
if compgen -G "houdini_scripts/otls/*.hda" >/dev/null; then
    cp houdini_scripts/otls/*.hda "$dest/otls/"
fi
# Copy to a temporary name, then rename: a running Houdini that has the old library mapped
# keeps its copy intact.
cp "$lib" "$dest/python/upres/lib/.libupres.so.tmp"
mv -f "$dest/python/upres/lib/.libupres.so.tmp" "$dest/python/upres/lib/libupres.so"
echo "installed upres into $dest; now: export HOUDINI_PACKAGE_DIR=$dest"
