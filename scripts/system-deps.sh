#!/usr/bin/env bash
# Debian packages the tests need (EGL/Mesa for MuJoCo offscreen, ffmpeg for video peers,
# chromium for the web viewer's browser tests).
# Installs only what is missing; needs root (CI runs as root).
set -u
need=()
ldconfig -p | grep -q 'libEGL.so.1' || need+=(libegl1 libegl-mesa0)
ldconfig -p | grep -q 'libGL.so.1' || need+=(libgl1)
[ -e /usr/lib/x86_64-linux-gnu/dri/swrast_dri.so ] || ls /usr/lib/*/dri/*swrast* >/dev/null 2>&1 || need+=(libgl1-mesa-dri)
command -v ffmpeg >/dev/null 2>&1 || need+=(ffmpeg)
command -v chromium >/dev/null 2>&1 || need+=(chromium)
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "system-deps: installing ${need[*]}"
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}") >/dev/null 2>&1 \
      || echo "system-deps: could not install ${need[*]}" >&2
  else
    echo "system-deps: missing ${need[*]} (run as root to install)" >&2
  fi
fi
exit 0
