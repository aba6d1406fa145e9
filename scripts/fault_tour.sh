#!/usr/bin/env bash
# The fault scenarios of docs/hard-cases.md ("Faults"), done by hand: what the user sees (exit
# code, stderr) and what is on disk afterwards.  Usage:
#   scripts/fault_tour.sh [DIR]        (default: a new temporary folder; needs the loopgel command)
# The full-disk case mounts a 200 KiB tmpfs on DIR/tiny (needs root; skipped otherwise).
set -u
DIR=${1:-$(mktemp -d)}
mkdir -p "$DIR"
cd "$DIR" || exit 1
LOOPGEL=${LOOPGEL:-loopgel}
PYTHON=${PYTHON:-$(dirname "$(command -v "$LOOPGEL")")/python}  # the loopgel environment's (numpy, meshio)
set -m  # background runs get the usual SIGINT (a shell without job control ignores it there)

strip() {  # a loop gel strip cooled in 8 protocol steps (a few seconds)
  cat <<EOF
name = "strip"
[grid]
elements = [40, 2, 1]
[materials.plain]
l = 0
[materials.loops]
l = 5
[layout]
default = "plain"
[[layout.region]]
i = [0, 19]
material = "loops"
[protocol]
T_init = 30.0
EOF
  for T in 28 26 24 22 20 18 16 14; do printf '[[protocol.step]]\nT = %s.0\nincrements = 3\n' "$T"; done
  cat <<EOF
[[boundary.fix]]
nodes = { i = 0, j = 0, k = 0 }
[[boundary.fix]]
nodes = { i = 1, j = 0, k = 0 }
dofs = ["y", "z"]
[[boundary.fix]]
nodes = { i = 0, j = 1, k = 0 }
dofs = ["z"]
EOF
}
strip > strip.toml
sed 's/"strip"/"strip20"/; s/elements = \[40, 2, 1\]/elements = [20, 2, 1]/; s/i = \[0, 19\]/i = [0, 9]/' \
  strip.toml > strip20.toml

show() {  # show TITLE: run the rest, print exit code, stderr and the folder
  local title=$1; shift
  echo "=== $title"
  echo "\$ $*"
  "$@" > out.txt 2> err.txt
  echo "exit code $?; stderr:"; sed 's/^/  | /' err.txt
}
listing() { echo "on disk ($1):"; (cd "$1" && ls -A | tr '\n' ' '); echo; }
wait_for() { while [ ! -e "$1" ]; do sleep 0.01; done; }

rm -rf ref && $LOOPGEL run strip.toml --out ref --quiet > /dev/null

for sig in KILL TERM INT; do
  rm -rf "sig$sig"
  $LOOPGEL run strip.toml --out "sig$sig" --quiet > /dev/null 2> "err$sig.txt" &
  pid=$!
  wait_for "sig$sig/state_001.npz"
  kill -s "$sig" "$pid"
  wait "$pid"; rc=$?
  echo "=== SIG$sig after state_001.npz appeared: exit code $rc; stderr:"; sed 's/^/  | /' "err$sig.txt"
  listing "sig$sig"
  show "--resume after SIG$sig" $LOOPGEL run strip.toml --out "sig$sig" --quiet --resume
  $PYTHON - "sig$sig" <<'EOF'
import json, sys
import numpy as np
r = json.load(open(f"{sys.argv[1]}/result.json"))
with np.load(f"{sys.argv[1]}/state_007.npz") as a, np.load("ref/state_007.npz") as b:
    d = float(np.max(np.abs(a["ck_x"] - b["ck_x"])))
print(f"  resumed_from_step {r['resumed_from_step']}, converged {r['converged']}, "
      f"max |x - x_uninterrupted| = {d:.1e}")
EOF
done

rm -rf busy
$LOOPGEL run strip.toml --out busy --quiet > /dev/null 2>&1 &
pid=$!
wait_for busy/state_000.npz
kill -STOP "$pid"
show "a second run into a busy folder" $LOOPGEL run strip20.toml --out busy --quiet
show "a --resume into the busy folder" $LOOPGEL run strip.toml --out busy --quiet --resume
kill -CONT "$pid"
while wait "$pid"; rc=$?; [ "$rc" -gt 128 ] && kill -0 "$pid" 2> /dev/null; do :; done  # (wait also returns on the stop)
echo "the first run, continued: exit code $rc"
listing busy

rm -rf foreign && mkdir foreign && echo "my notes" > foreign/notes.txt
show "a foreign non-empty folder" $LOOPGEL run strip.toml --out foreign --quiet
listing foreign

rm -rf other && cp -r ref other
show "--resume with another scene's folder" $LOOPGEL run strip20.toml --out other --quiet --resume
rm -rf part && $LOOPGEL run strip.toml --out part --quiet --stop-after 3 > /dev/null
cp part/state_002.npz saved.npz
head -c 500 saved.npz > part/state_002.npz
show "--resume with a truncated state file" $LOOPGEL run strip.toml --out part --quiet --resume
listing part
cp saved.npz part/state_002.npz
"$PYTHON" -c "
import json, numpy as np
d = dict(np.load('part/state_002.npz'))
m = json.loads(str(d['meta'])); m['fingerprint'] = '0123456789abcdef'; d['meta'] = np.array(json.dumps(m))
np.savez('part/state_002.npz', **d)"
show "--resume with a state file of another scene (fingerprint)" $LOOPGEL run strip.toml --out part --quiet --resume
cp saved.npz part/state_002.npz
show "--resume with the other solver" $LOOPGEL run strip.toml --out part --quiet --resume --solver fem

echo x > afile
show "--out under a regular file" $LOOPGEL run strip.toml --out afile/sub --quiet
if [ "$(id -u)" != 0 ]; then
  mkdir -p ro && chmod 555 ro
  show "--out without write permission" $LOOPGEL run strip.toml --out ro/run --quiet
fi

if [ "$(id -u)" = 0 ] && mkdir -p tiny && mount -t tmpfs -o size=200k tmpfs tiny 2> /dev/null; then
  show "a full disk (200 KiB tmpfs), fresh run" $LOOPGEL run strip.toml --out tiny/run --quiet
  listing tiny/run
  df -k tiny | tail -1
  "$PYTHON" -c "
import glob, numpy as np, meshio
for f in sorted(glob.glob('tiny/run/*.npz')): np.load(f)['ck_x']
for f in sorted(glob.glob('tiny/run/*.vtu')): meshio.read(f)
print('  every state and VTU file left reads back complete')"
  mount -o remount,size=2m tiny
  show "--resume once there is space again" $LOOPGEL run strip.toml --out tiny/run --quiet --resume
  "$PYTHON" -c "
import json, numpy as np
r = json.load(open('tiny/run/result.json'))
with np.load('tiny/run/state_007.npz') as a, np.load('ref/state_007.npz') as b:
    print(f\"  resumed_from_step {r['resumed_from_step']}, max |x - x_uninterrupted| = {np.max(np.abs(a['ck_x'] - b['ck_x'])):.1e}\")"
  umount tiny
else
  echo "=== a full disk: skipped (no tmpfs mount here); see tests/test_bad_input.py"
fi
