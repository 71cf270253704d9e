#!/usr/bin/env bash
# One idempotent set-up for a fresh Debian 12 machine (as root, or with sudo):
#   1. Mesa's lavapipe software Vulkan from bookworm-backports (SAPIEN needs a Vulkan
#      device even without a GPU, and Debian 12's own Mesa 22.3 is rejected);
#   2. a virtualenv in .venv (override with IMANIP_VENV);
#   3. torch first (a CPU build unless IMANIP_TORCH says otherwise), then the project;
#   4. a check that prints what was installed (torch build, render device).
# Re-running it does only what is missing.
#
# torch: PyPI's Linux x86_64 wheels are CUDA builds (several GB). Where no GPU is wanted the
# CPU wheels come from PyTorch's CPU index (IMANIP_TORCH_INDEX, default below); if that index
# cannot be reached, pip's own configuration decides (a local mirror may serve CPU builds).
# IMANIP_TORCH_INDEX=none always uses pip's configuration.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${IMANIP_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
TORCH_SPEC="${IMANIP_TORCH:-torch==2.13.0}"
TORCH_INDEX="${IMANIP_TORCH_INDEX:-https://download.pytorch.org/whl/cpu}"
EXTRAS="${IMANIP_EXTRAS:-dev}"

log() { printf '[setup] %s\n' "$*"; }

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    if command -v sudo >/dev/null 2>&1; then SUDO="sudo"; fi
fi

have_lavapipe() {
    # A Mesa >= 23 lavapipe ICD is what SAPIEN accepts.
    local v
    v="$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)"
    [ -n "$v" ] || return 1
    dpkg --compare-versions "$v" ge 23 && ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1
}

install_vulkan() {
    if have_lavapipe; then
        log "lavapipe $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers) already installed"
        return
    fi
    if ! command -v apt-get >/dev/null 2>&1; then
        log "no apt-get: install a Mesa >= 23 lavapipe (mesa-vulkan-drivers) by hand"; return
    fi
    if [ "$(id -u)" -ne 0 ] && [ -z "$SUDO" ]; then
        log "not root and no sudo: cannot install system packages; see README 'Rendering'"; return
    fi
    local codename
    codename="$(. /etc/os-release && echo "${VERSION_CODENAME:-}")"
    if [ "$codename" != "bookworm" ]; then
        # Newer Debian/Ubuntu releases ship a recent enough Mesa in their main suite.
        $SUDO apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq mesa-vulkan-drivers libvulkan1
        return
    fi
    # Enable the backports suite on the machine's own mirror: we only extend the
    # Suites line of the existing deb822 source (or add a line reusing the existing
    # URI), never writing a host name of our own.
    local src=/etc/apt/sources.list.d/debian.sources
    if [ -f "$src" ]; then
        if ! grep -qE '^Suites:.*\bbookworm-backports\b' "$src"; then
            log "adding bookworm-backports to $src"
            # Append to the first Suites line that lists bookworm itself as a word.
            $SUDO sed -i -E '0,/^Suites:(.*[[:space:]]bookworm([[:space:]].*)?)$/s//Suites:\1 bookworm-backports/' "$src"
        fi
    elif [ -f /etc/apt/sources.list ]; then
        if ! grep -qE 'bookworm-backports' /etc/apt/sources.list /etc/apt/sources.list.d/*.list 2>/dev/null; then
            local uri
            uri="$(awk '$1=="deb" && $3=="bookworm" {print $2; exit}' /etc/apt/sources.list)"
            [ -n "$uri" ] || { log "cannot find the Debian mirror in /etc/apt/sources.list"; exit 1; }
            echo "deb $uri bookworm-backports main" | $SUDO tee /etc/apt/sources.list.d/imanip-backports.list >/dev/null
        fi
    fi
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq -t bookworm-backports \
        mesa-vulkan-drivers libvulkan1
}

ensure_venv_module() {
    # Debian and Ubuntu ship Python without ensurepip unless python3-venv is installed.
    if "$PY" -c "import ensurepip, venv" >/dev/null 2>&1; then return; fi
    if ! command -v apt-get >/dev/null 2>&1 || { [ "$(id -u)" -ne 0 ] && [ -z "$SUDO" ]; }; then
        log "$PY cannot create virtualenvs (no ensurepip): install python3-venv"; exit 1
    fi
    local minor
    minor="$("$PY" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
    log "installing python3-venv (python$minor-venv)"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3-venv "python$minor-venv" \
        || DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3-venv
}

torch_index_args() {
    # The CPU index, if it answers within a few seconds; else pip's configuration.
    [ "$TORCH_INDEX" != "none" ] || return 0
    if command -v curl >/dev/null 2>&1 \
        && curl -fsS --max-time 8 -o /dev/null "$TORCH_INDEX/torch/" 2>/dev/null; then
        echo "--index-url $TORCH_INDEX --extra-index-url https://pypi.org/simple"
    else
        log "$TORCH_INDEX cannot be reached: torch comes from pip's configured index" >&2
    fi
}

install_python() {
    ensure_venv_module
    if [ ! -x "$VENV/bin/python" ]; then
        log "creating virtualenv $VENV"
        "$PY" -m venv "$VENV"
    fi
    local pip="$VENV/bin/pip"
    "$pip" install -q --upgrade pip >/dev/null
    if ! "$VENV/bin/python" -c "import torch" >/dev/null 2>&1; then
        local index
        index="$(torch_index_args)"
        log "installing $TORCH_SPEC ${index:+($index)}"
        # shellcheck disable=SC2086
        "$pip" install -q "$TORCH_SPEC" $index
    fi
    log "installing imanip[$EXTRAS]"
    "$pip" install -q -e "$ROOT[$EXTRAS]"
}

install_vulkan
install_python
mkdir -p "${XDG_RUNTIME_DIR:-/tmp/imanip-runtime}" && chmod 700 "${XDG_RUNTIME_DIR:-/tmp/imanip-runtime}"
"$VENV/bin/python" -c "import torch; print('[setup] torch', torch.__version__, '(CUDA ' + torch.version.cuda + ')' if torch.version.cuda else '(CPU build)')"
# The simulator's render device and every package version (imanip doctor exits 1 on a failed check).
"$VENV/bin/imanip" doctor || log "imanip doctor reports a problem (above): see README 'Rendering'"
log "done: activate with 'source $VENV/bin/activate'"
