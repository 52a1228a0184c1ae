#!/usr/bin/env bash
# tests/systemd/run.sh DEB: the Debian package under real systemd.
#
# Runs inside the guest of scripts/vcan-systemd (systemd as PID 1, can0 a
# vcan interface, a throw-away root), as root: installs DEB with dpkg -i and
# drives the service with systemctl, journalctl and can-utils, against the
# packaged configuration unchanged (interface can0). Prints PASS/FAIL per
# check and "N passed, N failed"; exits 1 if any check failed. Not for a
# real machine: it edits /etc/damper-ecu, kills the daemon and purges the
# package.
set -uo pipefail

DEB=${1:?usage: tests/systemd/run.sh DEB | --expect}
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
LVDT="$ROOT/scripts/lvdt-frame.py"
IF=can0
ETC=/etc/damper-ecu
U=damper-ecu
# The packaged configuration is the packed layout (dbc/damper-packed.dbc):
# LVDT_FRONT (0x100) carries FL and FR, LVDT_REAR (0x101) RL and RR, and
# DAMPER_CMD (0x108) the four setpoints. Each LVDT message carries a left
# corner (DEFL_L, RATE_L) and a right one (DEFL_R, RATE_R), with different
# values, so that a setpoint in the wrong place of DAMPER_CMD is seen.
DEFL_L=-0.01234
RATE_L=0.5
DEFL_R=0.015
RATE_R=-0.3
# LVDT frames in a row that bring corners back from fail-safe: more than
# recovery_frames (10 in the packaged configuration, read from it).
BURST=12
# Bursts tried in turn until one is answered: the guest's emulated CPU, on a
# loaded host, sometimes handles a burst more than the 3 ms LVDT timeout
# after it came (stale: never used, by design).
ATTEMPTS=3
# The gain a reload switches to (stable for the packaged vehicle at 1 ms).
K_NEW="[-1500.0, 800.0]"
# The guest's CPU is emulated: a Python start costs seconds there (more once
# the daemon keeps it busy with 4 kHz of fail-safe frames). So everything
# Python computes is computed before the package is installed: the LVDT
# frames (scripts/lvdt-frame.py --packed, as canplayer logs) and the expected eq. 13 currents
# (tests/systemd/eq13.py, from the repository's vehicle and gain files, which
# the package ships unchanged: checked after install). scripts/test-systemd
# computes them on the host and passes them as DAMPER_SYSTEMD_EXPECT (a file
# of shell assignments from `tests/systemd/run.sh --expect`); without it they
# are computed here. Decoding the bus is awk (tests/systemd/frames.awk).
# frame AXLE COUNTER: LVDT_FRONT (FL left, FR right) or LVDT_REAR with the
# values swapped (RL right, RR left), so that every corner's place in
# DAMPER_CMD is checked: FL and RR get the left values, FR and RL the right.
frame() {
  if [ "$1" = front ]; then python3 "$LVDT" --packed front "$DEFL_L" "$RATE_L" "$DEFL_R" "$RATE_R" "$2"
  else python3 "$LVDT" --packed rear "$DEFL_R" "$RATE_R" "$DEFL_L" "$RATE_L" "$2"; fi
}
expect() {
  local axle c k a
  # canplayer logs (sent back to back: canplayer -t -g 0), $ATTEMPTS of each:
  # PAIRS_n, LVDT_FRONT and LVDT_REAR of one period, $BURST periods; then per
  # axle BURST_AXLE_n, $BURST frames. The counters go on from one to the next
  # (a log not sent makes the next one's first frame a counter jump: dropped
  # or taken as lost frames, the rest of it in sequence).
  for ((a = 1; a <= ATTEMPTS; a++)); do
    local pair=""
    for ((c = (a - 1) * BURST; c < a * BURST; c++)); do
      pair+="(0.000000) $IF $(frame front $((c % 16)))"$'\n'"(0.000000) $IF $(frame rear $((c % 16)))"$'\n'
    done
    printf 'PAIRS_%d=%q\n' "$a" "$pair"
  done
  for axle in front rear; do
    for ((a = 1; a <= ATTEMPTS; a++)); do
      local burst=""
      for ((c = (ATTEMPTS + a - 1) * BURST; c < (ATTEMPTS + a) * BURST; c++)); do
        burst+="(0.000000) $IF $(frame "$axle" $((c % 16)))"$'\n'
      done
      printf 'BURST_%s_%d=%q\n' "${axle^^}" "$a" "$burst"
    done
  done
  for k in L R; do
    local d="DEFL_$k" r="RATE_$k"
    echo "WANT_PACKAGED_$k=$(python3 "$HERE/eq13.py" "$ROOT/config/vehicle.toml" "$ROOT/config/gain.toml" "${!d}" "${!r}")"
    echo "WANT_NEW_$k=$(python3 "$HERE/eq13.py" "$ROOT/config/vehicle.toml" "$(tr -d '[] ' <<<"$K_NEW")" "${!d}" "${!r}")"
  done
}
if [ "$DEB" = --expect ]; then expect; exit 0; fi
if [ -s "${DAMPER_SYSTEMD_EXPECT:-}" ]; then
  source "$DAMPER_SYSTEMD_EXPECT"
else
  eval "$(expect)"
fi
T=$(mktemp -d /tmp/systemd-test.XXXXXX)

passed=0
failed=0
now_ms() { local n; n=$(date +%s%N); echo $((n / 1000000)); }
t0=$(now_ms)
# elapsed START_MS: seconds since START_MS, one decimal
elapsed() { local d=$(( $(now_ms) - $1 )); printf '%d.%d' $((d / 1000)) $(((d % 1000) / 100)); }
pass() { echo "PASS [$(elapsed "$t0") s] $*"; passed=$((passed + 1)); }
fail() { echo "FAIL [$(elapsed "$t0") s] $*"; failed=$((failed + 1)); }
note() { echo "     $*"; }
prop() { systemctl show -p "$1" --value "$U"; }
# journal lines of the unit since the last mark
mark() { journalctl -q -n 0 --show-cursor 2>/dev/null | sed -n 's/^-- cursor: //p' > "$T/cursor"; }
since() {
  local c
  c=$(cat "$T/cursor" 2>/dev/null)
  if [ -n "$c" ]; then journalctl -q --no-pager -o cat --after-cursor="$c" "$@"
  else journalctl -q --no-pager -o cat "$@"; fi
}
# wait_for SECONDS CMD...: polls CMD every 0.2 s.
wait_for() {
  local deadline=$(( $(date +%s) + $1 )); shift
  until "$@" >/dev/null 2>&1; do
    [ "$(date +%s)" -ge "$deadline" ] && return 1
    sleep 0.2
  done
}
# dump_start NAME: candump of DAMPER_CMD (0x108) and the LVDT messages (0x100,
# 0x101: the sends, for their order and time) into $T/NAME.log, returning once
# candump is seen to record (the daemon sends fail-safe frames every period,
# so the first line comes within milliseconds of candump's socket being
# bound). A fixed sleep was not enough: with the guest busy, candump bound its
# socket after the cansend and the only semi-active answer was missed.
dump_start() {
  candump -L "$IF,108:7FF,100:7FE" > "$T/$1.log" 2>/dev/null & echo $! > "$T/candump.pid"
  wait_for 10 test -s "$T/$1.log" || note "candump wrote nothing within 10 s"
}
dump_stop() { sleep "${1:-0.3}"; kill "$(cat "$T/candump.pid")" 2>/dev/null; wait "$(cat "$T/candump.pid")" 2>/dev/null; }
# near GOT WANT: within half the DBC's 1 mA step
near() { awk -v a="$1" -v b="$2" 'BEGIN { d = a - b; if (d < 0) d = -d; exit(d <= 0.0005 + 1e-9 ? 0 : 1) }'; }
# frames WHAT LOG [ID]: tests/systemd/frames.awk
frames() { awk -v what="$1" -v id="${3:-}" -f "$HERE/frames.awk" "$2"; }
summary() { frames summary "$1"; }
# all_fail_safe LOG: DAMPER_CMD frames, every corner in them only fail-safe, at 0.5 A.
all_fail_safe() {
  local s
  s=$(summary "$1")
  [ "$(grep -c . <<<"$s")" = 4 ] && ! grep -q -E 'semi_active|passive' <<<"$s" && ! grep -v -q 'currents=0.500$' <<<"$s"
}
# answer NAME CMD...: runs CMD (the LVDT sends) under a candump; the first
# DAMPER_CMD frame with a semi-active corner (frames.awk first-semi: a line
# "CORNER MODE CURRENT" per corner, then how many LVDT frames were logged
# before it and how long after the last of them it came) into $T/NAME.first.
answer() {
  local name=$1; shift
  dump_start "$name"
  "$@"
  dump_stop 0.5
  awk -v what=first-semi -v need="${NEED:-1}" -f "$HERE/frames.awk" "$T/$name.log" > "$T/$name.first"
}
# attempts NAME LOGS CHECK...: answer NAME play LOGS_1, _2, ... until
# CHECK NAME succeeds; $T/NAME.first and NAME.log are those of the last
# attempt, $tries how many were made.
attempts() {
  local name=$1 logs=$2; shift 2
  for ((tries = 1; tries <= ATTEMPTS; tries++)); do
    answer "$name" play "${logs}_$tries"
    "$@" "$name" && return 0
    sleep 0.5
  done
  tries=$ATTEMPTS
  return 1
}
# in_answer NAME CORNER: "MODE CURRENT" of CORNER in that frame
in_answer() { awk -v c="$2" '$1 == c { print $2, $3 }' "$T/$1.first"; }
# answer_field NAME KEY: lvdt_before or delay_ms of that frame
answer_field() { tr ' ' '\n' < "$T/$1.first" | sed -n "s/^$2=//p"; }
# semi_near NAME CORNER WANT: CORNER semi-active in that frame, within half a mA of WANT
semi_near() { local m; m=$(in_answer "$1" "$2"); [ "${m% *}" = semi_active ] && near "${m#* }" "$3"; }
# fail_safe_in NAME CORNER: CORNER fail-safe at 0.5 A in that frame
fail_safe_in() { [ "$(in_answer "$1" "$2")" = "fail_safe 0.500" ]; }
# shown NAME: the frame on one line
shown() { tr '\n' ' ' < "$T/$1.first" 2>/dev/null; }
# play LOG: canplayer log LOG (written from the variable of that name), its
# frames back to back. Not single cansends: in this emulated guest the daemon
# handles a frame 1-2 ms after the kernel got it, and an LVDT_FRONT alone
# (RL and RR still to come) is timed out (3 ms, from its receive time) before
# the hold-off timer has sent it; a burst is handled at once.
play() { printf '%s' "${!1}" > "$T/$1.log"; canplayer -t -g 0 -I "$T/$1.log"; }

echo "== damper-ecu under systemd $(systemctl --version | head -n 1 | cut -d' ' -f2), kernel $(uname -r), $(systemctl is-system-running)"
ip link show "$IF" >/dev/null 2>&1 || { fail "setup: no $IF in the guest"; echo "$passed passed, $failed failed"; exit 1; }

# ---- install ----------------------------------------------------------------
s=$(now_ms)
if dpkg -i "$DEB" > "$T/dpkg.log" 2>&1; then
  pass "dpkg -i $(basename "$DEB") ($(elapsed "$s") s)"
else
  fail "dpkg -i: $(tail -n 5 "$T/dpkg.log")"
fi
getent passwd "$U" > "$T/passwd" && pass "system user from sysusers.d: $(cut -d: -f1,3,6,7 "$T/passwd")" \
  || fail "no user $U after install (postinst systemd-sysusers)"
[ "$(systemctl is-enabled "$U" 2>&1)" = enabled ] && pass "enabled on install" \
  || fail "not enabled on install: $(systemctl is-enabled "$U" 2>&1)"
wait_for 20 systemctl is-active --quiet "$U"
[ "$(systemctl is-active "$U")" = active ] && pass "started on install (active, MainPID $(prop MainPID))" \
  || fail "not active after install: $(systemctl status --no-pager "$U" 2>&1 | tail -n 8)"
# Every file in /etc/damper-ecu is a conffile: the configuration (packed
# layout), the four DBCs (the packed one it names, the per-corner, FD and
# authenticated FD ones for the examples), vehicle and gain. C collation:
# '-' before '.'.
conf=$(dpkg-query -W -f='${Conffiles}\n' "$U" | awk 'NF{print $1}' | LC_ALL=C sort | tr '\n' ' ')
want_conf="$ETC/damper-ecu.toml $ETC/damper-fd-secoc.dbc $ETC/damper-fd.dbc $ETC/damper-packed.dbc $ETC/damper.dbc $ETC/gain.toml $ETC/vehicle.toml "
same=1
for f in vehicle.toml gain.toml; do cmp -s "$ETC/$f" "$ROOT/config/$f" || same=0; done
for f in damper-packed.dbc damper.dbc damper-fd.dbc damper-fd-secoc.dbc; do cmp -s "$ETC/$f" "$ROOT/dbc/$f" || same=0; done
for f in damper-ecu-per-corner.toml damper-ecu-fd.toml damper-ecu-fd-secoc.toml; do
  cmp -s "/usr/share/doc/$U/examples/$f" "$ROOT/config/$f" || same=0
done
cmp -s "/usr/share/doc/$U/examples/secoc.conf" "$ROOT/packaging/secoc.conf" || same=0
cmp -s "$ETC/damper-ecu.toml" "$ROOT/packaging/etc/damper-ecu.toml" || same=0
if [ "$conf" = "$want_conf" ] && [ $same = 1 ] && grep -q '^interface = "can0"' "$ETC/damper-ecu.toml" \
    && grep -q '^dbc = "damper-packed.dbc"' "$ETC/damper-ecu.toml" && grep -q '^bitrate = 1_000_000' "$ETC/damper-ecu.toml"; then
  pass "conffiles: $conf(as in the repository; interface can0, dbc damper-packed.dbc, 1 Mbit/s; examples in /usr/share/doc/$U/examples)"
else
  fail "conffiles: '$conf' (want '$want_conf'), or their content (or the examples') differs from config/, dbc/ and packaging/etc/"
fi

# ---- start: READY=1, fail-safe until the first frame, eq. 13 ----------------
systemctl stop "$U"
mark
dump_start start
s=$(now_ms)
systemctl start "$U"; rc=$?
start_s=$(elapsed "$s")
state=$(systemctl is-active "$U")
sleep 0.5
dump_stop 0
# The daemon's stderr reaches the journal a little after READY=1 reaches PID 1.
wait_for 10 bash -c "journalctl -q -o cat -u $U --after-cursor='$(cat "$T/cursor")' | grep -q 'damper-ecu running'"
if [ $rc = 0 ] && [ "$state" = active ] && since -u "$U" | grep -q "damper-ecu running"; then
  pass "systemctl start returns once READY=1: active in $start_s s, journal: $(since -u "$U" | grep -m1 -o 'damper-ecu running.*')"
else
  fail "systemctl start: rc $rc, state $state; journal: $(since -u "$U" | tail -n 5)"
fi
# Real time: SCHED_FIFO at the unit's priority (set by systemd), memory
# locked by the daemon (VmLck), and one journal line saying so (no warning).
pid=$(prop MainPID)
want_prio=$(sed -n 's/^CPUSchedulingPriority=//p' /usr/lib/systemd/system/$U.service)
sched=$(chrt -p "$pid" 2>&1 | tr '\n' ' ')
vmlck=$(awk '/^VmLck:/ {print $2}' "/proc/$pid/status" 2>/dev/null)
rt=$(since -u "$U" | grep 'real time:')
if [ -n "$want_prio" ] && grep -q "policy: SCHED_FIFO" <<<"$sched" && grep -q "priority: $want_prio\b" <<<"$sched" \
    && [ "${vmlck:-0}" -gt 0 ] && [ "$(grep -c . <<<"$rt")" = 1 ] && ! grep -q WARN <<<"$rt"; then
  pass "real time: chrt -p $pid: SCHED_FIFO priority $want_prio (CPUSchedulingPriority=$want_prio), VmLck $vmlck kB; journal: ${rt#*INFO }"
else
  fail "real time: want SCHED_FIFO priority '${want_prio:-?}' and VmLck > 0: chrt: $sched; VmLck '${vmlck:-?}' kB; journal: ${rt:-no real-time line}"
fi
if all_fail_safe "$T/start.log"; then
  pass "fail-safe on every corner before any LVDT frame: $(summary "$T/start.log" | awk '{print $1 ":" $2}' | tr '\n' ' ')"
else
  fail "before any LVDT frame, expected DAMPER_CMD (0x108) with only fail-safe 0.5 A on every corner: $(summary "$T/start.log")"
fi
# The command frames themselves: CRC-8/SAE-J1850 (frames.awk, independent of
# the Rust codec) and the rolling counter, +1 per frame.
chk=$(frames check "$T/start.log")
if grep -q -E '^frames=[1-9][0-9]* bad_crc=0 bad_length=0 counter_gaps=0$' <<<"$chk"; then
  pass "DAMPER_CMD frames since the start: $chk (CRC and counter checked in awk)"
else
  fail "DAMPER_CMD frames since the start: $chk"
fi
# LVDT_FRONT and LVDT_REAR of $BURST periods, every corner in startup
# (trusted at once): DAMPER_CMD goes once both have come, the four setpoints
# in it (the first frame with all four semi-active).
all_packaged() {
  semi_near "$1" FL "$WANT_PACKAGED_L" && semi_near "$1" FR "$WANT_PACKAGED_R" \
    && semi_near "$1" RL "$WANT_PACKAGED_R" && semi_near "$1" RR "$WANT_PACKAGED_L"
}
NEED=4 attempts pairs PAIRS all_packaged
if all_packaged pairs; then
  pass "($tries of $ATTEMPTS) LVDT_FRONT + LVDT_REAR (left $DEFL_L m, $RATE_L m/s; right $DEFL_R m, $RATE_R m/s; rear swapped): DAMPER_CMD FL $(in_answer pairs FL), FR $(in_answer pairs FR), RL $(in_answer pairs RL), RR $(in_answer pairs RR) A; eq. 13 with the packaged K: $WANT_PACKAGED_L (FL, RR), $WANT_PACKAGED_R (FR, RL) A"
else
  fail "LVDT_FRONT + LVDT_REAR: no DAMPER_CMD with FL RR $WANT_PACKAGED_L, FR RL $WANT_PACKAGED_R semi-active ('$(shown pairs)'): $(summary "$T/pairs.log")"
fi

# ---- reload --------------------------------------------------------------------
pid=$(prop MainPID)
cp "$ETC/gain.toml" "$T/gain.toml.orig"
sed -i "s/^k = .*/k = $K_NEW/" "$ETC/gain.toml"
mark
systemctl reload "$U"
if wait_for 10 bash -c "journalctl -q -o cat -u $U --after-cursor='$(cat "$T/cursor")' | grep -q 'configuration reloaded'"; then
  # Every corner has timed out since: RL and RR come back after
  # recovery_frames valid LVDT_REAR frames in a row ($BURST are sent), and
  # with FL and FR in fail-safe, DAMPER_CMD goes at once.
  rear_new() { semi_near "$1" RL "$WANT_NEW_R" && semi_near "$1" RR "$WANT_NEW_L" && fail_safe_in "$1" FL && fail_safe_in "$1" FR; }
  attempts burst-rear BURST_REAR rear_new; rear_tries=$tries
  if rear_new burst-rear && [ "$(prop MainPID)" = "$pid" ]; then
    pass "systemctl reload applies K = $K_NEW: LVDT_REAR frames answered with RL $(in_answer burst-rear RL), RR $(in_answer burst-rear RR) A (eq. 13: $WANT_NEW_R, $WANT_NEW_L A), FL FR fail-safe, same PID $pid (burst $rear_tries of $ATTEMPTS)"
  else
    fail "after reload to K = $K_NEW: first semi-active DAMPER_CMD '$(shown burst-rear)', want RL $WANT_NEW_R RR $WANT_NEW_L semi-active, FL FR fail_safe 0.500; PID $pid -> $(prop MainPID): $(summary "$T/burst-rear.log")"
  fi
else
  fail "systemctl reload: no 'configuration reloaded' in the journal: $(since -u "$U" | tail -n 5)"
fi
cp "$ETC/gain.toml" "$T/gain.toml.new"
printf 'k = [-1500.0,\n' > "$ETC/gain.toml"
mark
systemctl reload "$U"; rc=$?
if wait_for 10 bash -c "journalctl -q -o cat -u $U --after-cursor='$(cat "$T/cursor")' | grep -q 'reload refused'"; then
  why=$(since -u "$U" | grep -m1 'reload refused')
  # FL and FR back after recovery_frames LVDT_FRONT frames in a row.
  front_new() { semi_near "$1" FL "$WANT_NEW_L" && semi_near "$1" FR "$WANT_NEW_R" && fail_safe_in "$1" RL && fail_safe_in "$1" RR; }
  # The daemon's own counters of FL (its "corner counters" line, every
  # stats_log_period_s) before and after the bursts, for the recovery check.
  fl_line() { grep -m1 'corner counters corner="FL"'; }
  l0=$(journalctl -q --no-pager -o cat -u "$U" _PID="$pid" | tac | fl_line)
  if [ -z "$l0" ]; then
    # No counters line of this process in the journal yet (or journald did
    # not tag it with the PID): wait for the next one, before the bursts.
    mark
    wait_for 15 bash -c "journalctl -q -o cat -u $U --after-cursor='$(cat "$T/cursor")' | grep -q 'corner counters corner=\"FL\"'"
    l0=$(since -u "$U" | fl_line)
  fi
  attempts burst BURST_FRONT front_new; front_tries=$tries
  mark
  wait_for 15 bash -c "journalctl -q -o cat -u $U --after-cursor='$(cat "$T/cursor")' | grep -q 'corner counters corner=\"FL\"'"
  l1=$(since -u "$U" | fl_line)
  if [ "$(systemctl is-active "$U")" = active ] && [ "$(prop MainPID)" = "$pid" ] \
      && front_new burst && grep -q "gain.toml" <<<"$why"; then
    pass "broken gain.toml refused on reload, still active (PID $pid), FL $(in_answer burst FL) A, FR $(in_answer burst FR) A with the previous K (burst $front_tries of $ATTEMPTS); journal: ${why#*WARN }"
  else
    fail "broken reload: state $(systemctl is-active "$U"), PID $pid -> $(prop MainPID), first semi-active DAMPER_CMD '$(shown burst)' (want FL $WANT_NEW_L FR $WANT_NEW_R), journal: $why"
  fi
  # Recovery: of the valid frames in a row (ok, from the daemon's counters;
  # stale ones are neither ok nor counted towards it), the first
  # recovery_frames - 1 bring no setpoint, each one after that brings one
  # (setpoints: fresh ones sent; the held repeats on the bus are not counted).
  rf=$(sed -n 's/^recovery_frames = \([0-9]*\).*/\1/p' "$ETC/damper-ecu.toml")
  num() { sed -n "s/.* $1=\([0-9]*\).*/\1/p" <<<"$2"; }
  delta() { local a b; a=$(num "$1" "$l0"); b=$(num "$1" "$l1"); echo $(( ${b:-0} - ${a:-0} )); }
  d_ok=$(delta ok); d_sp=$(delta setpoints); d_stale=$(delta stale)
  # At most: a frame handled more than the timeout after the previous valid
  # one's arrival (the guest lagging) restarts the count. FL must have been
  # in fail-safe before (after the pairs: ok, then timed out).
  if [ -n "$rf" ] && grep -q 'state=FailSafe' <<<"$l0" && [ -n "$l1" ] && [ "$d_sp" -ge 1 ] \
      && [ "$d_sp" -le $((d_ok - rf + 1)) ]; then
    pass "recovery from fail-safe (recovery_frames = $rf): FL's counters over $front_tries LVDT_FRONT burst(s) of $BURST: $d_ok valid, $d_stale stale, $d_sp setpoints (at most valid - $rf + 1 = $((d_ok - rf + 1)))"
  else
    fail "recovery (recovery_frames = '${rf:-?}', $front_tries burst(s)): FL ok +${d_ok:-?}, setpoints +${d_sp:-?}, stale +${d_stale:-?}; before: '${l0:-none}'; after: '${l1:-none}'"
  fi
else
  fail "broken reload (systemctl rc $rc): no 'reload refused' in the journal: $(since -u "$U" | tail -n 5)"
fi
cp "$T/gain.toml.orig" "$ETC/gain.toml"
mark
systemctl reload "$U"
wait_for 10 bash -c "journalctl -q -o cat -u $U --after-cursor='$(cat "$T/cursor")' | grep -q 'configuration reloaded'" \
  || fail "reload back to the packaged gain: $(since -u "$U" | tail -n 3)"

# ---- watchdog, crash, bad config at start ----------------------------------------
n0=$(prop NRestarts)
pid=$(prop MainPID)
mark
s=$(now_ms)
kill -STOP "$pid"
if wait_for 60 bash -c "[ \$(systemctl show -p NRestarts --value $U) -gt $n0 ] && systemctl is-active --quiet $U"; then
  took=$(elapsed "$s")
  dump_start after-watchdog
  dump_stop 0.5
  wd=$(since -u "$U" | grep -m1 -i 'watchdog timeout')
  if [ -n "$wd" ] && all_fail_safe "$T/after-watchdog.log"; then
    pass "kill -STOP: watchdog abort and restart in $took s (NRestarts $n0 -> $(prop NRestarts), PID $pid -> $(prop MainPID)), fail-safe on the bus again; journal: $wd"
  else
    fail "after kill -STOP: watchdog line '$wd'; bus: $(summary "$T/after-watchdog.log"); journal: $(since -u "$U" | grep -v 'corner counters' | tail -n 12)"
  fi
else
  fail "kill -STOP: no restart within 60 s (NRestarts $(prop NRestarts), state $(systemctl is-active "$U")): $(since -u "$U" | tail -n 8)"
  kill -CONT "$pid" 2>/dev/null
fi
since -u "$U" > "$T/journal-watchdog.txt"

n0=$(prop NRestarts)
pid=$(prop MainPID)
mark
s=$(now_ms)
# Rust's std installs a SIGSEGV handler (stack-overflow guard): a SIGSEGV
# sent from outside (no faulting address in the guard page) makes it restore
# the default action and return, so the first kill -SEGV is survived and a
# second one kills. A real fault re-executes the faulting instruction and dies.
kill -SEGV "$pid"
sleep 1.5
segv_note="the first SIGSEGV killed it"
if kill -0 "$pid" 2>/dev/null && [ "$(prop MainPID)" = "$pid" ]; then
  segv_note="the first SIGSEGV was survived (Rust std's handler), the second killed it"
  kill -SEGV "$pid"
fi
if wait_for 30 bash -c "[ \$(systemctl show -p NRestarts --value $U) -gt $n0 ] && systemctl is-active --quiet $U"; then
  pass "kill -SEGV: restarted in $(elapsed "$s") s (NRestarts $n0 -> $(prop NRestarts), PID $pid -> $(prop MainPID)), $segv_note; journal: $(since -u "$U" | grep -m1 -E 'status=11|SEGV' )"
else
  fail "kill -SEGV: not restarted within 30 s: $(since -u "$U" | tail -n 8)"
fi

cp "$ETC/damper-ecu.toml" "$T/damper-ecu.toml.orig"
sed -i 's/^max_current_a = .*/max_current_a = "lots"/' "$ETC/damper-ecu.toml"
systemctl reset-failed "$U"
n0=$(prop NRestarts)
mark
systemctl restart "$U" 2>/dev/null; rc=$?
sleep 4   # RestartSec=1: a retry would have happened by now
st=$(prop ExecMainStatus)
why=$(since -u "$U" | grep -m1 'invalid configuration')
if [ $rc != 0 ] && [ "$(systemctl is-active "$U")" = failed ] && [ "$st" = 2 ] && [ "$(prop NRestarts)" = "$n0" ] && [ -n "$why" ]; then
  pass "bad config at start: exit 2, failed, not retried (NRestarts stays $n0 after 4 s); journal: $why"
else
  fail "bad config at start: systemctl rc $rc, state $(systemctl is-active "$U"), ExecMainStatus $st, NRestarts $n0 -> $(prop NRestarts); journal: $(since -u "$U" | tail -n 6)"
fi
cp "$T/damper-ecu.toml.orig" "$ETC/damper-ecu.toml"
systemctl reset-failed "$U"
systemctl start "$U" || fail "start after restoring the config: $(since -u "$U" | tail -n 5)"

# ---- an authenticated bus: the key as a credential, the state in StateDirectory ----
# The packaged example of the authenticated CAN FD layout, the packaged unit
# drop-in (LoadCredential=, StateDirectory=) and a key in /etc/credstore: the
# service reads its key from $CREDENTIALS_DIRECTORY under the unchanged
# sandbox, raises its trip counter in /var/lib/damper-ecu at every start,
# and authenticates what it sends (24-byte DAMPER_CMD frames).
cp "$ETC/damper-ecu.toml" "$T/damper-ecu.toml.plain"
ip link set "$IF" down && ip link set "$IF" mtu 72 && ip link set "$IF" up
sed -e "s/^interface = .*/interface = \"$IF\"/" -e 's|^dbc = "\.\./dbc/|dbc = "|' \
  "/usr/share/doc/$U/examples/damper-ecu-fd-secoc.toml" > "$ETC/damper-ecu.toml"
install -d -m 0700 /etc/credstore
printf 'lvdt 000102030405060708090a0b0c0d0e0f\necu 101112131415161718191a1b1c1d1e1f\n' > /etc/credstore/damper-ecu.key
chmod 0400 /etc/credstore/damper-ecu.key
install -D -m 0644 "/usr/share/doc/$U/examples/secoc.conf" "/etc/systemd/system/$U.service.d/secoc.conf"
systemctl daemon-reload
trip_of() { sed -n 's/^trip = //p' /var/lib/damper-ecu/freshness 2>/dev/null; }
mark
systemctl restart "$U"; rc=$?
dump_start secoc
dump_stop 0.5
trip1=$(trip_of)
started=$(since -u "$U" | grep -m1 -o 'authenticated messages: freshness state started.*')
cmd_len=$(awk '$3 ~ /^108##/ { split($3, a, "##"); print (length(a[2]) - 1) / 2; exit }' "$T/secoc.log")
state_mode=$(stat -c '%a %U' /var/lib/damper-ecu/freshness 2>/dev/null)
systemctl restart "$U"
trip2=$(trip_of)
if [ $rc = 0 ] && [ "$(systemctl is-active "$U")" = active ] && [ -n "$started" ] && [ "$trip1" = 1 ] && [ "$trip2" = 2 ] \
    && [ "$cmd_len" = 24 ] && [ "$state_mode" = "600 $U" ]; then
  pass "authenticated bus: key from LoadCredential=, freshness state $state_mode in StateDirectory (trip $trip1, then $trip2 after a restart), DAMPER_CMD $cmd_len-byte FD frames; journal: ${started}"
else
  fail "authenticated bus: rc $rc, state $(systemctl is-active "$U"), trips '$trip1' '$trip2', DAMPER_CMD length '$cmd_len', state file '$state_mode'; journal: $(since -u "$U" | tail -n 6)"
fi
rm -f "/etc/systemd/system/$U.service.d/secoc.conf"
systemctl daemon-reload
cp "$T/damper-ecu.toml.plain" "$ETC/damper-ecu.toml"
systemctl restart "$U" || fail "restart on the plain config: $(since -u "$U" | tail -n 5)"

# ---- stop ------------------------------------------------------------------------
mark
dump_start stop
s=$(now_ms)
systemctl stop "$U"; rc=$?
stop_s=$(elapsed "$s")
dump_stop 0.3
last=$(frames last "$T/stop.log")
if [ $rc = 0 ] && [ "$(systemctl is-active "$U")" = inactive ] && [ "$(prop ExecMainStatus)" = 0 ] && [ "$(prop Result)" = success ] \
    && [ "$(grep -c -E '^(FL|FR|RL|RR) fail_safe 0.500$' <<<"$last")" = 4 ] && since -u "$U" | grep -q 'fail-safe sent on every corner'; then
  pass "systemctl stop in $stop_s s: last DAMPER_CMD frame fail-safe 0.5 A on every corner, inactive, exit 0"
else
  fail "systemctl stop: rc $rc, state $(systemctl is-active "$U"), ExecMainStatus $(prop ExecMainStatus), Result $(prop Result); last frames: $(tr '\n' ' ' <<<"$last"); journal: $(since -u "$U" | tail -n 4)"
fi

# ---- sandbox -------------------------------------------------------------------------
score=$(systemd-analyze security --no-pager "$U" 2>&1 | sed -n 's/.*Overall exposure level for [^:]*: \([0-9.]*\).*/\1/p')
if [ -n "$score" ] && awk -v s="$score" 'BEGIN { exit(s <= 1.5 ? 0 : 1) }'; then
  pass "systemd-analyze security $U: exposure $score (<= 1.5)"
else
  fail "systemd-analyze security $U: exposure '${score:-?}' (want <= 1.5): $(systemd-analyze security --no-pager "$U" 2>&1 | grep '✗' | head -n 12)"
fi

# ---- removal --------------------------------------------------------------------------
systemctl start "$U"
dpkg -r "$U" > "$T/dpkg-r.log" 2>&1; rc=$?
if [ $rc = 0 ] && [ "$(systemctl is-active "$U" 2>&1)" != active ] && [ ! -e /usr/bin/damper-ecu ] \
    && [ -f "$ETC/damper-ecu.toml" ] && [ "$(dpkg-query -W -f='${db:Status-Abbrev}' "$U" 2>/dev/null)" = "rc " ]; then
  pass "dpkg -r: service stopped ($(systemctl is-active "$U" 2>&1)), binary gone, conffiles kept (status rc)"
else
  fail "dpkg -r: rc $rc, state $(systemctl is-active "$U" 2>&1), $(ls "$ETC" 2>&1 | tr '\n' ' '), status '$(dpkg-query -W -f='${db:Status-Abbrev}' "$U" 2>&1)': $(tail -n 3 "$T/dpkg-r.log")"
fi
dpkg -P "$U" > "$T/dpkg-p.log" 2>&1; rc=$?
if [ $rc = 0 ] && [ ! -e "$ETC/damper-ecu.toml" ] && ! dpkg-query -W "$U" >/dev/null 2>&1; then
  pass "dpkg -P: conffiles removed"
else
  fail "dpkg -P: rc $rc, $(ls "$ETC" 2>&1 | tr '\n' ' ')"
fi

echo "== journal of the unit (last 15 lines)"
journalctl -q --no-pager -u "$U" -n 15 -o short-monotonic
echo "== guest test time $(elapsed "$t0") s"
echo "$passed passed, $failed failed"
[ "$failed" = 0 ]
