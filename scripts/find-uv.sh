#!/usr/bin/env bash
# Print a usable uv; install it with pip (into the user site) when none is found.
set -eu
if command -v uv >/dev/null 2>&1 && uv --version >/dev/null 2>&1; then command -v uv; exit 0; fi
if [ -x "$HOME/.local/bin/uv" ]; then echo "$HOME/.local/bin/uv"; exit 0; fi
py=$(command -v python3)
"$py" -m pip install --quiet --user uv >&2 || "$py" -m pip install --quiet uv >&2
if command -v uv >/dev/null 2>&1; then command -v uv; exit 0; fi
if [ -x "$HOME/.local/bin/uv" ]; then echo "$HOME/.local/bin/uv"; exit 0; fi
"$py" -c 'import uv, sys; print(uv.find_uv_bin())'
