# Sourced by the scripts: headless rendering through OSMesa where it is installed.
if [ -z "${MUJOCO_GL:-}" ] && ldconfig -p 2>/dev/null | grep -q libOSMesa; then
  export MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa
fi
