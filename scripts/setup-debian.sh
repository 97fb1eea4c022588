#!/usr/bin/env bash
# Installs what building and testing upres needs on Debian/Ubuntu (run as root, or with sudo
# available). Idempotent and quiet when everything is already there, so it is cheap to call
# before every build; never prompts (safe with CI=true and no stdin).
#
# Needed: a C toolchain (build-essential) and pkg-config for crates that build C code, a Rust
# toolchain >= the rust-version in Cargo.toml, Python 3 with numpy for the C ABI / ctypes tests,
# and for the OpenVDB bridge (cargo feature `vdb`, on by default) Debian's OpenVDB 10 with the
# headers it needs but does not pull in (Boost), libclang for bindgen, and the tools the tests
# check outputs with (pyopenvdb + numpy under /usr/bin/python3, vdb_print). Set UPRES_NO_VDB=1
# to skip the OpenVDB packages (then build with `cargo test --no-default-features`). Blender
# (Debian's 3.4, linked against the same OpenVDB 10) runs the tests of Blender's liquid caches
# and of the add-on (tests/blender.rs; skipped without it); UPRES_NO_BLENDER=1 leaves it out.
set -euo pipefail

MIN_RUST="1.85"
APT_PACKAGES=(build-essential pkg-config)
# The Python and Houdini tests (tests/python.rs, tests/houdini.rs) drive libupres.so from Python
# through ctypes and numpy.
APT_PACKAGES+=(python3 python3-numpy)
VDB_PACKAGES=(g++ libopenvdb-dev libboost-dev libclang-dev python3-openvdb python3-numpy
    libopenvdb-tools)
if [ "${UPRES_NO_BLENDER:-0}" != "1" ]; then
    VDB_PACKAGES+=(blender)
fi

log() { echo "setup-debian: $*" >&2; }

as_root() {
    if [ "$(id -u)" -eq 0 ]; then
        "$@"
    elif command -v sudo >/dev/null 2>&1; then
        sudo -n "$@"
    else
        log "need root (or sudo) to run: $*"
        exit 1
    fi
}

missing=()
for pkg in "${APT_PACKAGES[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$pkg")
    fi
done
# A machine with the tools but without the Debian packages (e.g. a custom image) is fine too.
if [ ${#missing[@]} -gt 0 ] && command -v cc >/dev/null 2>&1 && command -v make >/dev/null 2>&1 \
    && command -v pkg-config >/dev/null 2>&1 && command -v c++ >/dev/null 2>&1 \
    && { [ -n "${UPRES_TEST_PYTHON:-}" ] || /usr/bin/python3 -c 'import numpy' 2>/dev/null; }; then
    missing=()
fi
# The OpenVDB packages have no shortcut: headers and libraries must come from Debian.
if [ "${UPRES_NO_VDB:-0}" != "1" ]; then
    for pkg in "${VDB_PACKAGES[@]}"; do
        if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
            missing+=("$pkg")
        fi
    done
fi
if [ ${#missing[@]} -gt 0 ]; then
    if ! command -v apt-get >/dev/null 2>&1; then
        log "missing ${missing[*]} and no apt-get: install them with your package manager"
        exit 1
    fi
    log "installing ${missing[*]}"
    export DEBIAN_FRONTEND=noninteractive
    as_root apt-get update -qq
    as_root apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# Rust: the rustup toolchain if there is one, else Debian's (if recent enough).
export PATH="$HOME/.cargo/bin:$PATH"
if ! command -v cargo >/dev/null 2>&1; then
    if command -v apt-get >/dev/null 2>&1; then
        log "no cargo found: trying Debian's rustc and cargo"
        export DEBIAN_FRONTEND=noninteractive
        as_root apt-get update -qq
        as_root apt-get install -y -qq --no-install-recommends rustc cargo >/dev/null || true
    fi
fi
if ! command -v cargo >/dev/null 2>&1; then
    log "no Rust toolchain: install Rust >= $MIN_RUST (https://rustup.rs) and run this again"
    exit 1
fi
have="$(rustc --version | awk '{print $2}')"
if [ "$(printf '%s\n%s\n' "$MIN_RUST" "$have" | sort -V | head -n1)" != "$MIN_RUST" ]; then
    log "rustc $have is older than the required $MIN_RUST: install a newer Rust (https://rustup.rs)"
    exit 1
fi
log "ok (rustc $have, $(cargo --version | awk '{print $2}'))"
