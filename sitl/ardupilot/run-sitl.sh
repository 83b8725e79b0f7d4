#!/usr/bin/env bash
# Start a user-built ArduCopter SITL binary in a private network namespace (loopback only) with
# groundcam's parameters, run COMMAND in the same namespace, and stop the vehicle when it ends.
#
#   sitl/ardupilot/run-sitl.sh [ARDUCOPTER] -- COMMAND [ARG...]
#
# ARDUCOPTER: the binary (build/sitl/bin/arducopter of an ArduPilot tree; see README.md here), or
# $ARDUCOPTER. COMMAND reaches the vehicle at tcp:127.0.0.1:5760 (SERIAL0) and 5762 (SERIAL1).
# Its exit status is the script's. Settings (environment):
#   SITL_PARAMS    groundcam's parameter file (default: groundcam-sitl.parm beside this script)
#   SITL_DEFAULTS  ArduPilot's copter defaults (default: Tools/autotest/default_params/copter.parm
#                  of the tree the binary was built in)
#   SITL_HOME      LAT,LON,ALT,HEADING of home (default: ArduPilot's CMAC field, -35.363261,
#                  149.165230,584,353)
#   SITL_SPEEDUP   simulation speed (default 1: real time, what a live camera needs)
#   SITL_DIR       working directory for eeprom.bin and logs (default: a new temporary one, kept)
#   SITL_ARGS      more arguments for arducopter
# The vehicle's own output goes to $SITL_DIR/arducopter.log.
set -euo pipefail

here=$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)
die() {
  echo "run-sitl.sh: $*" >&2
  exit 2
}

if [[ "${GROUNDCAM_SITL_INSIDE:-}" != 1 ]]; then
  bin=${ARDUCOPTER:-}
  if [[ $# -gt 0 && "$1" != -- ]]; then
    bin=$1
    shift
  fi
  [[ "${1:-}" == -- ]] && shift
  [[ -n "$bin" ]] || die "no arducopter binary: give its path as the first argument or set ARDUCOPTER (build it as sitl/ardupilot/README.md says)"
  [[ -f "$bin" && -x "$bin" ]] || die "$bin is not an executable file (build it as sitl/ardupilot/README.md says)"
  [[ $# -gt 0 ]] || die "no command: run-sitl.sh [ARDUCOPTER] -- COMMAND [ARG...]"
  bin=$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")
  defaults=${SITL_DEFAULTS:-$(dirname "$bin")/../../../Tools/autotest/default_params/copter.parm}
  [[ -f "$defaults" ]] || die "ArduPilot's copter.parm not found at $defaults: set SITL_DEFAULTS"
  params=${SITL_PARAMS:-$here/groundcam-sitl.parm}
  [[ -f "$params" ]] || die "parameter file $params not found"
  dir=${SITL_DIR:-$(mktemp -d -t groundcam-sitl.XXXXXX)}
  mkdir -p "$dir"
  command -v unshare >/dev/null || die "unshare (util-linux) is missing"
  command -v ip >/dev/null || die "ip (iproute2) is missing"
  # Root makes the namespace directly; anyone else through a user namespace mapped to root.
  ns=(unshare -n)
  [[ $(id -u) == 0 ]] || ns=(unshare -r -n)
  export GROUNDCAM_SITL_INSIDE=1 SITL_BIN=$bin SITL_DEFAULTS_FILE=$(cd "$(dirname "$defaults")" && pwd)/$(basename "$defaults")
  export SITL_PARAMS_FILE=$(cd "$(dirname "$params")" && pwd)/$(basename "$params") SITL_DIR=$dir
  exec "${ns[@]}" "${BASH_SOURCE[0]}" "$@"
fi

# Inside the namespace: only loopback, so nothing reaches or leaves the machine's network.
ip link set lo up
home=${SITL_HOME:--35.363261,149.165230,584,353}
# The vehicle runs in $SITL_DIR (its eeprom.bin and logs); COMMAND in the caller's directory,
# so that relative paths in it still mean what they meant.
# shellcheck disable=SC2086 # SITL_ARGS is a list of words
(cd "$SITL_DIR" && exec "$SITL_BIN" --model + --speedup "${SITL_SPEEDUP:-1}" --home "$home" -I0 --wipe \
  --defaults "$SITL_DEFAULTS_FILE,$SITL_PARAMS_FILE" --serial0 tcp:0 --serial1 tcp:2 \
  ${SITL_ARGS:-} >arducopter.log 2>&1) &
vehicle=$!
stop() {
  kill "$vehicle" 2>/dev/null || true
  wait "$vehicle" 2>/dev/null || true
}
trap stop EXIT
# Wait (at most 30 s) until SERIAL0 listens; the command may connect to either port after that.
for _ in $(seq 300); do
  kill -0 "$vehicle" 2>/dev/null || {
    tail -20 "$SITL_DIR/arducopter.log" >&2
    die "arducopter exited during start-up (log: $SITL_DIR/arducopter.log)"
  }
  ss -Hltn 'sport = :5760' | grep -q . && break
  sleep 0.1
done
ss -Hltn 'sport = :5760' | grep -q . || die "arducopter is not listening on 5760 after 30 s (log: $SITL_DIR/arducopter.log)"
echo "run-sitl.sh: arducopter (pid $vehicle) listens on tcp:127.0.0.1:5760 and :5762; work dir $SITL_DIR" >&2
set +e
"$@"
rc=$?
exit $rc
