#!/usr/bin/env bash
# Create or update .venv/ in the repository root with everything rtm3d needs on a machine with
# no ROS install: pinned Python deps, ROS 2 Jazzy from pip, vision_msgs built from its interface
# definitions (interfaces/vision_msgs) when `import vision_msgs` fails, rtm3d's own interfaces
# (interfaces/rtm3d_msgs: tracked objects with velocities), and rtm3d itself (editable).
# Idempotent: a second run only checks. Facts behind each step: ../shared/ROS_ON_PIP.md.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
py="${PYTHON:-python3}"
venv="$root/.venv"
log() { echo "[setup] $*" >&2; }

if [ ! -x "$venv/bin/python" ]; then
  log "creating $venv"
  "$py" -m venv "$venv"
fi
vpy="$venv/bin/python"
stamp="$venv/.rtm3d-requirements.sha"
want="$(sha256sum requirements.txt requirements-build.txt | sha256sum | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null)" != "$want" ]; then
  log "installing pinned requirements (first run: about a minute)"
  # requirements-build.txt: colcon + rosidl, for vision_msgs here and the colcon-build test.
  "$vpy" -m pip install -q --disable-pip-version-check -r requirements.txt -r requirements-build.txt
  echo "$want" > "$stamp.deps"
fi

# The interface packages in interfaces/: vision_msgs (only where the distribution's is absent), then
# rtm3d_msgs (ours, which needs vision_msgs). Each is built into the venv prefix, where the ROS wheels'
# bootstrapper already puts lib/ on LD_LIBRARY_PATH and share/ holds the ament index. A package we built
# is rebuilt when its definitions change (the digest in .rtm3d-interface-<name>.sha).
interface_digest() { find "interfaces/$1" -type f | LC_ALL=C sort | xargs sha256sum | sha256sum | cut -d' ' -f1; }
build_interface() {  # $1 = package name: colcon-build interfaces/$1 alone, merge the install into the venv
  local name="$1" work inc npinc
  inc="$("$vpy" -c "import sysconfig; print(sysconfig.get_paths()['include'])")"
  npinc="$("$vpy" -c "import numpy; print(numpy.get_include())")"
  # The ROS wheels' CMake files name include folders of the machine they were built on.
  for pair in "/opt/python/cp311-cp311/include/python3.11=$inc" \
              "/opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include=$npinc"; do
    dst="${pair%%=*}"; src="${pair#*=}"
    if [ ! -e "$dst" ]; then mkdir -p "$(dirname "$dst")"; ln -s "$src" "$dst"; fi
  done
  work="$(mktemp -d)"
  mkdir -p "$work/src"
  cp -r "interfaces/$name" "$work/src/"
  (
    cd "$work"
    export AMENT_PREFIX_PATH="$venv" CMAKE_PREFIX_PATH="$venv" PATH="$venv/bin:$PATH"
    "$venv/bin/colcon" --log-base "$work/log" build --merge-install --install-base "$work/install" \
      --build-base "$work/build" --cmake-args -DPython3_EXECUTABLE="$vpy" -DBUILD_TESTING=OFF \
      > "$work/build.log" 2>&1 || { tail -40 "$work/build.log" >&2; exit 1; }
  ) || { rm -rf "$work"; return 1; }
  # Merge into the venv: lib/*.so, lib/python3.11/site-packages/<name>, share/<name>, the ament index.
  cp -a "$work/install/lib/." "$venv/lib/"
  cp -a "$work/install/share/." "$venv/share/"
  if [ -d "$work/install/include" ]; then cp -a "$work/install/include/." "$venv/include/"; fi
  rm -rf "$work"
}
for iface in "vision_msgs:Detection3DArray" "rtm3d_msgs:TrackedObject3DArray"; do
  name="${iface%%:*}"; probe="${iface#*:}"
  mark="$venv/.rtm3d-interface-$name.sha"
  digest="$(interface_digest "$name")"
  if "$vpy" -c "import $name.msg" >/dev/null 2>&1 && { [ ! -e "$mark" ] || [ "$(cat "$mark")" = "$digest" ]; }; then
    continue  # the distribution's package, or ours and up to date
  fi
  log "building $name from interfaces/$name (about 15 s)"
  build_interface "$name" || { log "$name did not build"; exit 1; }
  "$vpy" -c "import $name.msg as m; m.$probe()" || { log "$name built but does not import"; exit 1; }
  echo "$digest" > "$mark"
done

if ! "$vpy" -c "import rtm3d_core, msg_adapters, rtm3d_ros" >/dev/null 2>&1 || [ "$(cat "$stamp" 2>/dev/null)" != "$want" ] \
   || [ setup.py -nt "$venv/.rtm3d-installed" ]; then
  log "installing rtm3d (editable)"
  "$vpy" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
  touch "$venv/.rtm3d-installed"
fi
mv -f "$stamp.deps" "$stamp" 2>/dev/null || true
"$vpy" -c "import rclpy, vision_msgs.msg, rtm3d_msgs.msg, sensor_msgs.msg, rtm3d_core, msg_adapters, rtm3d_ros"
log "ready: $venv"
