#!/usr/bin/awk -f
# Decodes the DAMPER_CMD frames (id 108) of a `candump -L` log, packed layout
# (dbc/damper-packed.dbc: CurrentSetpoint_FL/FR/RL/RR 11 bits at 1 mA from
# bits 0, 11, 22, 33; Mode_FL..RR 2 bits at 44, 46, 48, 50: 0 passive,
# 1 semi_active, 2 fail_safe; Counter 52|4; CRC byte 7, CRC-8/SAE-J1850 over
# the id as two bytes, low first, and bytes 0..6). For tests/systemd/run.sh;
# plain POSIX awk (mawk), no Python: the guest is an emulated CPU and Python
# starts slowly. Other ids in the log (LVDT frames) are counted, not decoded.
#   awk -v what=summary -f frames.awk LOG   per corner: frames, by mode, currents
#   awk -v what=first-semi ...              the first frame with a semi-active
#                                           corner: per corner mode and current,
#                                           then "lvdt_before=N delay_ms=D
#                                           since_first_ms=F" (LVDT frames logged
#                                           before it, the time since the last and
#                                           since the first of them); exit 1 if none
#   awk -v what=last ...                    per corner: mode and current of the last frame
#   awk -v what=check ...                   frames=N bad_crc=N bad_length=N counter_gaps=N
#   -v need=N: first-semi looks for a frame with at least N semi-active corners (default 1)
#   -v id=ID: the command id (default 108)
function hex(s,    i, n) {
  n = 0
  s = toupper(s)
  for (i = 1; i <= length(s); i++) n = n * 16 + index("0123456789ABCDEF", substr(s, i, 1)) - 1
  return n
}
# bits START LEN of the little-endian payload in b[0..]
function field(start, len,    k, i, v) {
  v = 0
  for (k = len - 1; k >= 0; k--) {
    i = start + k
    v = v * 2 + int(b[int(i / 8)] / 2 ^ (i % 8)) % 2
  }
  return v
}
function xor8(x, y,    k, r, p) {
  r = 0; p = 1
  for (k = 0; k < 8; k++) {
    if (int(x / p) % 2 != int(y / p) % 2) r += p
    p *= 2
  }
  return r
}
function crc8(idn,    crc, i) {
  crc = tab[xor8(255, idn % 256)]
  crc = tab[xor8(crc, int(idn / 256) % 8)]
  for (i = 0; i < 7; i++) crc = tab[xor8(crc, b[i])]
  return 255 - crc
}
function line(c) { return sprintf("%s %s %.3f", corner[c], names[mode[c]], cur[c]) }
BEGIN {
  names[0] = "passive"; names[1] = "semi_active"; names[2] = "fail_safe"; names[3] = "mode3"
  corner[0] = "FL"; corner[1] = "FR"; corner[2] = "RL"; corner[3] = "RR"
  if (id == "") id = "108"
  id = toupper(id)
  if (what == "check") {
    for (n = 0; n < 256; n++) {
      c = n
      for (k = 0; k < 8; k++) c = c >= 128 ? xor8((c * 2) % 256, 29) : (c * 2) % 256
      tab[n] = c
    }
  }
}
NF >= 3 && index($3, "#") > 0 {
  split($3, p, "#")
  cid = toupper(p[1]); d = p[2]
  ts = substr($1, 2, length($1) - 2) + 0
  if (cid != id) { if (!others) first_ts = ts; others++; other_ts = ts; next }
  nframes++
  if (length(d) != 16) { badlen++; next }
  for (i = 0; i < 8; i++) b[i] = hex(substr(d, 2 * i + 1, 2))
  semi = 0
  if (need == "") need = 1
  for (c = 0; c < 4; c++) {
    cur[c] = field(11 * c, 11) / 1000
    mode[c] = field(44 + 2 * c, 2)
    if (mode[c] == 1) semi++
    bymode[c, mode[c]]++
    key = c SUBSEP sprintf("%.3f", cur[c])
    if (!(key in seen)) { seen[key] = 1; currents[c] = currents[c] (currents[c] == "" ? "" : ",") sprintf("%.3f", cur[c]) }
  }
  if (what == "first-semi" && semi >= need && !found) {
    for (c = 0; c < 4; c++) print line(c)
    printf "lvdt_before=%d delay_ms=%s since_first_ms=%s\n", others, others ? sprintf("%.3f", 1000 * (ts - other_ts)) : "none", others ? sprintf("%.3f", 1000 * (ts - first_ts)) : "none"
    found = 1
  }
  if (what == "check") {
    if (crc8(hex(id)) != b[7]) badcrc++
    cnt = field(52, 4)
    if (nframes > 1 && (cnt - lastcnt + 16) % 16 != 1) gaps++
    lastcnt = cnt
  }
  if (what == "last") for (c = 0; c < 4; c++) last[c] = line(c)
}
END {
  if (what == "first-semi") exit(found ? 0 : 1)
  if (what == "check") { printf "frames=%d bad_crc=%d bad_length=%d counter_gaps=%d\n", nframes, badcrc, badlen, gaps; exit }
  if (what == "last") { if (nframes) for (c = 0; c < 4; c++) print last[c]; exit }
  if (!nframes) exit
  for (c = 0; c < 4; c++) {
    s = corner[c] " frames=" nframes - badlen
    for (m = 0; m < 4; m++) if ((c, m) in bymode) s = s " " names[m] "=" bymode[c, m]
    print s " currents=" currents[c]
  }
}
