#!/usr/bin/env bash
# dpisim beside OpenFOAM's pisoFoam (Debian package `openfoam`, v1912), in one invocation, one
# job at a time: (1) the 3D laminar lid-driven cavity, (2) the 2D cavity to a steady state
# (accuracy vs Ghia et al. 1982), (3) the test rig with k-omega SST, flow-driven 60 L/min, a
# fixed number of steps. Prints the table of bench/openfoam/README.md and writes OUT/table.txt.
#
#   bench/openfoam/run.sh OUT        (from the repository root, after
#                                     cargo build --release && cargo test --release --test integration --no-run)
# Environment (defaults in brackets):
#   PARTS ["cavity3d cavity2d rig"], THREADS [1] (dpisim's RAYON_NUM_THREADS; pisoFoam runs serial)
#   PROJECTION [final] (dpisim's fluid.projection: final = one pressure solve per step, each_stage = two)
#   CAVITY_N [64] CAVITY_RE [400] CAVITY_DT [0.005] CAVITY_STEPS [100] CAVITY_TOL [1e-6]
#   CAV2D_N [64] CAV2D_RE [400] CAV2D_DT [0.005] CAV2D_STEPS [8000]
#   RIG_CASE [cases/rig_steady_60lpm.toml] RIG_DT [2e-6] RIG_STEPS [100] RIG_TOL [1e-6] RIG_STL_MM [0.375]
#   DPISIM_BIN [target/release/dpisim], DPISIM_TEST_BIN [newest target/release/deps/integration-*]
#   ROUNDS [1]: the cavities' timed runs, pisoFoam then dpisim, this many times in alternation;
#     each round's ratio is from two runs next to each other in time, and the last line gives
#     their median and the best rate of each code (this host's speed drifts by tens of % within
#     minutes, more than between two adjacent runs)
set -euo pipefail
OUT=${1:?usage: bench/openfoam/run.sh OUT}
HERE=$(cd "$(dirname "$0")" && pwd)
ROOT=$(cd "$HERE/../.." && pwd)
PY="python3 $HERE/foam.py"
PARTS=${PARTS:-"cavity3d cavity2d rig"}
THREADS=${THREADS:-1}
PROJECTION=${PROJECTION:-final}
DPISIM_BIN=${DPISIM_BIN:-$ROOT/target/release/dpisim}
DPISIM_TEST_BIN=${DPISIM_TEST_BIN:-$(ls -t "$ROOT"/target/release/deps/integration-* 2>/dev/null | grep -v '\.d$' | head -1)}
[ -x "$DPISIM_BIN" ] || { echo "no dpisim binary at $DPISIM_BIN (cargo build --release)"; exit 2; }
[ -x "$DPISIM_TEST_BIN" ] || { echo "no integration test binary (cargo test --release --test integration --no-run)"; exit 2; }
command -v pisoFoam >/dev/null || { echo "pisoFoam not found (apt-get install openfoam)"; exit 2; }
# Debian's OpenFOAM binaries are on PATH; they only need to find their etc/ folder.
export FOAM_ETC=${FOAM_ETC:-/usr/share/openfoam/etc} WM_PROJECT_DIR=${WM_PROJECT_DIR:-/usr/share/openfoam}
export FOAM_SIGFPE=false
mkdir -p "$OUT"
OUT=$(cd "$OUT" && pwd)
TABLE=$OUT/table.txt
load() { cut -d' ' -f1 /proc/loadavg; }
echo "# $(date -u '+%F %T') UTC, $(nproc) cores, dpisim $(git -C "$ROOT" rev-parse --short HEAD), OpenFOAM $(dpkg-query -W -f='${Version}' openfoam 2>/dev/null || echo '(version unknown)'), dpisim fluid.projection $PROJECTION" > "$TABLE"

# The timed runs of the cavity of the calling `cavity` (they read its locals d, n, nz, re, dt,
# steps, tol), each printing its result line. pisoFoam runs in $d/foam, logging to $d/foam/$1;
# dpisim writes its profiles into the folder $1 and logs to $2.
pisofoam_cavity() {
  (cd "$d/foam" && /usr/bin/time -f 'TIME wall %e user %U sys %S' pisoFoam > "$1" 2>&1) || { tail -20 "$d/foam/$1" >&2; exit 1; }
  $PY rate "$d/foam/$1" $((n * n * nz))
}
dpisim_cavity() {
  CAVITY_N=$n CAVITY_NZ=$nz CAVITY_RE=$re CAVITY_DT=$dt CAVITY_STEPS=$steps CAVITY_TOL=$tol CAVITY_OUT=$1 \
    CAVITY_PROJECTION=$PROJECTION RAYON_NUM_THREADS=$THREADS "$DPISIM_TEST_BIN" --ignored --exact fluid::bench_pisofoam_peer_cavity --nocapture \
    > "$2" 2>&1 || { tail -20 "$2" >&2; exit 1; }
  grep '^DPISIM' "$2"
}

cavity() { # name n nz re dt steps tol ghia|noghia
  local name=$1 n=$2 nz=$3 re=$4 dt=$5 steps=$6 tol=$7 ghia=$8 d=$OUT/$1
  rm -rf "$d" && mkdir -p "$d"
  $PY cavity "$d/foam" "$n" "$nz" "$re" "$dt" "$steps" "$tol"
  (cd "$d/foam" && blockMesh > log.blockMesh 2>&1)
  local l0; l0=$(load)
  local foam; foam=$(pisofoam_cavity log.pisoFoam)
  local l1; l1=$(load)
  local tend; tend=$(foamListTimes -case "$d/foam" -latestTime 2>/dev/null | tail -1)
  $PY profiles "$d/foam" "$n" "$nz" "$tend" "$d"
  local dp; dp=$(dpisim_cavity "$d" "$d/log.dpisim")
  local l2; l2=$(load)
  echo "$name ${n}x${n}x${nz} Re $re dt $dt steps $steps t_end $tend tol $tol" | tee -a "$TABLE"
  echo "  $foam load $l0/$l1" | tee -a "$TABLE"
  echo "  $dp load $l1/$l2" | tee -a "$TABLE"
  $PY compare "$d" "$ROOT/tests/data" "$re" "$ghia" | sed 's/^/  /' | tee -a "$TABLE"
  local rates="$(cpu_rate "$foam") $(cpu_rate "$dp")" r
  for ((r = 2; r <= ${ROUNDS:-1}; r++)); do
    (cd "$d/foam" && foamListTimes -rm > /dev/null 2>&1)
    foam=$(pisofoam_cavity log.pisoFoam.$r)
    dp=$(dpisim_cavity "$d/round$r" "$d/log.dpisim.$r")
    rates="$rates $(cpu_rate "$foam") $(cpu_rate "$dp")"
  done
  [ "${ROUNDS:-1}" -gt 1 ] && python3 -c "
import statistics
r = [float(x) for x in '$rates'.split()]
foam, dps = r[0::2], r[1::2]
ratios = [d / f for f, d in zip(foam, dps)]
print('  ROUNDS', len(foam), 'cell_steps_per_s_cpu pisoFoam', ' '.join(f'{x:.3e}' for x in foam), 'dpisim', ' '.join(f'{x:.3e}' for x in dps))
print(f'  ROUNDS ratio per round', ' '.join(f'{x:.2f}' for x in ratios), f'median {statistics.median(ratios):.2f}, best against best {max(dps) / max(foam):.2f}')" | tee -a "$TABLE"
  return 0
}

# The CPU-time rate (cell_steps_per_s_cpu) of a pisoFoam or dpisim result line.
cpu_rate() { grep -o 'cell_steps_per_s_cpu [0-9.e+-]*' <<<"$1" | awk '{print $2}'; }

rig() {
  local d=$OUT/rig dt=${RIG_DT:-2e-6} steps=${RIG_STEPS:-100} tol=${RIG_TOL:-1e-6} case=${RIG_CASE:-$ROOT/cases/rig_steady_60lpm.toml}
  rm -rf "$d" && mkdir -p "$d"
  # the end time a hair short of steps * dt, so that dpisim's "steps evened out to land on the
  # output time" (ceil(remaining / dt)) gives exactly `steps` steps, not one more from round-off
  local tend; tend=$(python3 -c "print(repr($dt * $steps * (1 - 1e-9)))")
  # dpisim: the same case transient from rest, dt fixed by dt_max_s (below the Courant limit),
  # one output row at the end (sections only there).
  local l0; l0=$(load)
  RAYON_NUM_THREADS=$THREADS /usr/bin/time -f 'TIME wall %e user %U sys %S' "$DPISIM_BIN" run "$case" \
    --set fluid.fidelity=transient --set fluid.projection="$PROJECTION" --set fluid.dt_max_s="$dt" --set fluid.pressure_tolerance="$tol" \
    --set case.end_time_s="$tend" --set output.interval_s="$tend" --set output.section_interval_s="$tend" \
    --out "$d/dpisim" > "$d/log.dpisim" 2>&1 || { tail -20 "$d/log.dpisim"; exit 1; }
  local l1; l1=$(load)
  read -r a_in a_out cells fluid_cells dsteps dwall <<<"$(python3 -c "
import json; s = json.load(open('$d/dpisim/summary.json'))
print(sum(p['area_mm2'] for p in s['fluid_inlets']) * 1e-6, sum(p['area_mm2'] for p in s['fluid_outlets']) * 1e-6,
      s['fluid_cells'], s['fluid_cells_in_fluid'], s['fluid_steps'], s['fluid_step_wall_time_s'])")"
  [ "$dsteps" = "$steps" ] || { echo "dpisim took $dsteps steps, not $steps: dt $dt is above its Courant limit"; exit 1; }
  # OpenFOAM: the same surface (finer STL for snapping), background hexes of the same cell size.
  "$DPISIM_BIN" geometry "$case" --stl "$d/rig.stl" --stl-resolution-mm "${RIG_STL_MM:-0.375}" > "$d/log.stl" 2>&1
  local cell; cell=$(python3 -c "import json; print(json.load(open('$d/dpisim/summary.json'))['fluid_cell_size_mm'])")
  $PY rig "$d/foam" "$d/rig.stl" "$cell" "$dt" "$steps" "$tol" 60 0.05 0.1 "$a_in" "$a_out" > "$d/log.setup"
  (cd "$d/foam" && blockMesh > log.blockMesh 2>&1 && snappyHexMesh -overwrite > log.snappyHexMesh 2>&1 && checkMesh > log.checkMesh 2>&1) \
    || { echo "meshing failed, see $d/foam/log.*"; exit 1; }
  local fcells; fcells=$($PY meshcells "$d/foam")
  # 60 L/min through the snapped outlet's own area (it differs from dpisim's open area by ~1 %)
  (cd "$d/foam" && postProcess -time 0 -func 'patchAverage(name=outlet,p)' > log.outletArea 2>&1)
  local a_mesh; a_mesh=$(grep -m1 'total area' "$d/foam/log.outletArea" | awk '{print $NF}')
  local u_mesh; u_mesh=$(python3 -c "import json; u = json.load(open('$d/foam/setup.json'))['u_outlet_m_s']; \
    k = max(range(3), key=lambda i: abs(u[i])); u[k] = (1 if u[k] > 0 else -1) * 60 / 60000 / $a_mesh; print(' '.join(repr(x) for x in u))")
  foamDictionary -case "$d/foam" -entry boundaryField/outlet/value -set "uniform ($u_mesh)" "$d/foam/0/U" > /dev/null
  echo "  OpenFOAM outlet area $a_mesh m^2 (dpisim $a_out), outlet velocity ($u_mesh) m/s" | tee -a "$TABLE"
  local l2; l2=$(load)
  (cd "$d/foam" && /usr/bin/time -f 'TIME wall %e user %U sys %S' pisoFoam > log.pisoFoam 2>&1) || { tail -20 "$d/foam/log.pisoFoam"; exit 1; }
  local l3; l3=$(load)
  local foam; foam=$($PY rate "$d/foam/log.pisoFoam" "$fcells")
  (cd "$d/foam" && postProcess -latestTime -func 'patchAverage(name=outlet,p)' > log.patchAverage 2>&1) || true
  local pout; pout=$(grep -m1 -o 'areaAverage(outlet) of p = [-0-9.e+]*' "$d/foam/log.patchAverage" | awk '{print $NF}')
  local ddp; ddp=$(python3 -c "import json; print(json.load(open('$d/dpisim/summary.json'))['final_pressure_drop_pa'])")
  echo "rig k-omega SST 60 L/min flow-driven, dt $dt, $steps steps, pressure relTol $tol" | tee -a "$TABLE"
  echo "  pressure drop at the end (inlets minus outlet, area-averaged): dpisim $ddp Pa, OpenFOAM $(python3 -c "print(-1.16 * float('${pout:-nan}'))") Pa" | tee -a "$TABLE"
  echo "  OPENFOAM mesh cells $fcells (snappyHexMesh level 0, cell $cell mm); $foam load $l2/$l3; $(grep '^TIME' "$d/foam/log.pisoFoam")" | tee -a "$TABLE"
  python3 -c "
s, w, c, f = $dsteps, $dwall, $cells, $fluid_cells
print(f'  DPISIM grid cells {c} (fluid-centred {f}), {s} steps, step wall {w:.2f} s, box cell_steps_per_s_wall {c*s/w:.4e}, fluid cell_steps_per_s_wall {f*s/w:.4e}, s_per_step {w/s:.4f}')" \
    | sed "s|\$| load $l0/$l1; $(grep '^TIME' "$d/log.dpisim")|" | tee -a "$TABLE"
  # the ratios from dpisim's whole-process CPU time (set-up included: lower bounds) against
  # pisoFoam's timed steps; per fluid cell is the like-for-like one (pisoFoam meshes the fluid only)
  read -r _ _ _ _ user _ sys <<<"$(grep '^TIME' "$d/log.dpisim")"
  python3 -c "
foam = $(cpu_rate "$foam"); cpu = $user + $sys; s, c, f = $dsteps, $cells, $fluid_cells
print(f'  RATIO dpisim / pisoFoam per cell-step, CPU: per box cell >= {c * s / cpu / foam:.2f}, per fluid cell >= {f * s / cpu / foam:.2f} (dpisim user + sys {cpu:.2f} s)')" | tee -a "$TABLE"
}

for part in $PARTS; do
  case $part in
    cavity3d) n=${CAVITY_N:-64}; cavity cavity3d "$n" "$n" "${CAVITY_RE:-400}" "${CAVITY_DT:-0.005}" "${CAVITY_STEPS:-100}" "${CAVITY_TOL:-1e-6}" noghia ;;
    cavity2d) cavity cavity2d "${CAV2D_N:-64}" 1 "${CAV2D_RE:-400}" "${CAV2D_DT:-0.005}" "${CAV2D_STEPS:-8000}" "${CAVITY_TOL:-1e-6}" ghia ;;
    rig) rig ;;
    *) echo "unknown part $part"; exit 2 ;;
  esac
done
echo "table: $TABLE"
