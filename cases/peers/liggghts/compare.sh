#!/usr/bin/env bash
# dpisim beside LIGGGHTS on the same scenes, in the same run, interleaved (README.md here,
# "What dpisim must match"; BENCHMARKS.md "## DEM").
#
#   cases/peers/liggghts/compare.sh [OUT]       (OUT defaults to cases/peers/liggghts/out/compare)
#
# Environment:
#   SCENES="A B"      A = cup filling from A_dose.dump, B = dense 10,000-particle box from
#                     OUT/B_settled.data (prepared by run.sh if missing, serial LIGGGHTS, not timed)
#   THREADS="1 2"     LIGGGHTS processes / dpisim rayon threads, interleaved
#   REPEAT=1          repetitions of the whole interleaved sequence
#   A_NRUN=300000     A: timed steps (both codes), then both settle in 5,000-step chunks to
#                     KE < 1e-4 sum(m g d) and the bed is measured by bed.py
#   B_NRUN=10000      B: timed steps on the settled bed (contact history empty at the start)
#   DPISIM_TEST_BIN   the integration-test binary (default: built by cargo test --release --no-run)
#
# One job at a time. Every run line gives the UTC time, the load averages, the command, the
# process wall/user/sys seconds; then the timed-loop rate of each code (LIGGGHTS "Loop time";
# dpisim the same loop, wall and CPU time), and for A the bed results of both from bed.py.
# Everything goes to stdout and OUT/compare.txt.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
root=$(cd "$here/../../.." && pwd)
out=${1:-$here/out/compare}
mkdir -p "$out"
out=$(cd "$out" && pwd)

SCENES=${SCENES:-"A B"}
THREADS=${THREADS:-"1 2"}
REPEAT=${REPEAT:-1}
A_NRUN=${A_NRUN:-300000}
B_NRUN=${B_NRUN:-10000}
log=$out/compare.txt
: > "$log"
say() { echo "$*" | tee -a "$log"; }

if [ -z "${DPISIM_TEST_BIN:-}" ]; then
    DPISIM_TEST_BIN=$(cd "$root" && cargo test --release --test integration --no-run 2>&1 |
        sed -n 's/.*(\(target\/release\/deps\/integration-[0-9a-f]*\)).*/\1/p' | tail -1)
    DPISIM_TEST_BIN=$root/$DPISIM_TEST_BIN
fi
say "# $(date -u +%FT%TZ) compare: dpisim $(cd "$root" && git rev-parse --short HEAD)$(cd "$root" && git diff --quiet HEAD -- src || echo '+dirty') test binary $DPISIM_TEST_BIN"
say "# host: $(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p')"

lig_out=$out/liggghts
mkdir -p "$lig_out"
if [[ " $SCENES " == *" B "* ]] && [ ! -f "$lig_out/B_settled.data" ]; then
    SCENES=B NPS=1 B_NRUN=100 B_PREP=1 "$here/run.sh" "$lig_out/prep" > "$out/B_prep.txt"
    cp "$lig_out/prep/B_settled.data" "$lig_out/prep/B_settled.dump" "$lig_out/"
fi

liggghts_run() { # scene np rep
    local d=$lig_out/$1_np$2_r$3
    mkdir -p "$d"
    [ "$1" = B ] && cp "$lig_out/B_settled.data" "$d/"
    SCENES=$1 NPS=$2 A_NRUN=$A_NRUN B_NRUN=$B_NRUN B_PREP=0 "$here/run.sh" "$d" > /dev/null
    grep -v '^summary\|^# summary\|^# LIGGGHTS\|^# host' "$d/results.txt" |
        grep -v ' bed mean_\| end ' | sed "s/^/LIGGGHTS /" | tee -a "$log"
}

dpisim_run() { # scene threads rep
    local env=(DEM_SCENE=$1 DEM_THREADS=$2)
    if [ "$1" = A ]; then
        env+=(DEM_STEPS=$A_NRUN DEM_SETTLE=1 DEM_OUT=$out/dpisim_A_t$2_r$3.dump)
    else
        env+=(DEM_STEPS=$B_NRUN DEM_B_DATA=$lig_out/B_settled.data DEM_OUT=$out/dpisim_B_t$2_r$3.dump)
    fi
    say "dpisim # $(date -u +%FT%TZ) scene $1 threads=$2 load: $(uptime | sed 's/.*load average: //')"
    say "dpisim # cmd: ${env[*]} $DPISIM_TEST_BIN --ignored --exact dem::bench_liggghts_peer_scene --nocapture"
    (cd "$root" && env "${env[@]}" /usr/bin/time -f "%e %U %S" -o "$out/time.txt" \
        "$DPISIM_TEST_BIN" --ignored --exact dem::bench_liggghts_peer_scene --nocapture 2>&1) |
        grep '^DPISIM' | sed "s/^/dpisim rep=$3 /" | tee -a "$log"
    say "dpisim # process wall/user/sys s: $(cat "$out/time.txt")"
    if [ "$1" = A ]; then
        python3 "$here/bed.py" cup "$out/dpisim_A_t$2_r$3.dump" | grep -v mean_overlap |
            sed "s/^/dpisim A threads=$2 rep=$3 bed /" | tee -a "$log"
    else
        python3 "$here/bed.py" box "$out/dpisim_B_t$2_r$3.dump" | grep 'coordination\|h_top\|max_overlap' |
            sed "s/^/dpisim B threads=$2 rep=$3 end /" | tee -a "$log"
    fi
}

for rep in $(seq "$REPEAT"); do
    for scene in $SCENES; do
        for t in $THREADS; do
            liggghts_run "$scene" "$t" "$rep"
            dpisim_run "$scene" "$t" "$rep"
        done
    done
done

say "# summary (particle-steps per second of the timed loop: wall clock, and per CPU-second)"
summary=$(grep -h 'timed\|^dpisim rep=.*rate=' "$log" | grep -v '^#' | sed 's/^/summary /')
say "$summary"
