#!/usr/bin/env bash
# Print the path of a Python >= 3.12 interpreter: PATH first, then pyenv's versions.
set -u
ok() { "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' 2>/dev/null; }
for name in python3.13 python3.12 python3; do
  p=$(command -v "$name" 2>/dev/null) || continue
  if ok "$p"; then readlink -f "$p"; exit 0; fi
done
root=$(pyenv root 2>/dev/null || echo "$HOME/.pyenv")
for p in "$root"/versions/3.12*/bin/python3.12 "$root"/versions/3.13*/bin/python3.13; do
  if [ -x "$p" ] && ok "$p"; then echo "$p"; exit 0; fi
done
echo "find-python: no Python >= 3.12 on PATH or under $root/versions" >&2
exit 1
