#!/usr/bin/env bash
# LIGGGHTS peer runs of dpisim's DEM benchmark scenes (README.md in this folder).
#
#   cases/peers/liggghts/run.sh [OUT]        (OUT defaults to cases/peers/liggghts/out, ignored by git)
#
# Environment:
#   SCENES="A B"   which scenes (A = cup filling, B = dense 10,000-particle box)
#   NPS="1 2"      process counts; 1 runs the binary directly (serial), N > 1 runs
#                  `mpirun -np N` on this host only (shared memory, loopback; no network)
#   B_PREP=auto    B's settled bed: auto = prepare it if OUT/B_settled.data is missing,
#                  1 = always prepare it again, 0 = never
#   A_NRUN=300000  A: timed steps after the insertion step (then settle to the KE threshold)
#   B_NRUN=10000   B: timed steps on the settled bed
#   REPEAT=1       timed runs per scene and process count (interleaved over NPS); the summary
#                  gives every rate and the best, as the host is shared and its load varies
#
# Runs one LIGGGHTS job at a time. Prints, and writes to OUT/results.txt, one line per timing
# and the bed results of A (bed.py). Logs in OUT/*.log, dumps in OUT/*.dump.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
out=${1:-$here/out}
mkdir -p "$out"
out=$(cd "$out" && pwd)
cd "$here"

SCENES=${SCENES:-"A B"}
NPS=${NPS:-"1 2"}
B_PREP=${B_PREP:-auto}
A_NRUN=${A_NRUN:-300000}
B_NRUN=${B_NRUN:-10000}
REPEAT=${REPEAT:-1}
results=$out/results.txt

# Open MPI: allowed as root in containers; keep every channel on this host.
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
# yield_when_idle: ranks waiting on a message yield the core (the host's cores are shared with
# other jobs; busy polling then costs up to 10x).
mpi_flags="--bind-to none --mca btl self,vader --mca oob_tcp_if_include lo --mca btl_tcp_if_include lo --mca mpi_yield_when_idle 1"

launcher() {
    if [ "$1" = 1 ]; then echo "liggghts"; else echo "mpirun -np $1 $mpi_flags liggghts"; fi
}

say() { echo "$*" | tee -a "$results"; }

# Sum of the "Loop time" lines FIRST..LAST (1-based, LAST = 0: to the end) of a log:
# prints "steps particle_steps seconds rate"; plus the pair/neigh/comm/other shares of line FIRST.
loops() {
    awk -v first="$2" -v last="$3" '
        /^Loop time of/ { n++; if (n >= first && (last == 0 || n <= last)) {
            t += $4; s += $9; ps += $9 * $12; procs = $6 } }
        n == first && /^(Pair|Neigh|Comm|Outpt|Other) +time/ { split($0, a, "[()]"); sh = sh sprintf("%s %s%% ", tolower($1), a[4] + 0) }
        END { printf "procs %d steps %d particle_steps %.6e loop_s %.3f rate %.4e [%s]\n", procs, s, ps, t, ps / t, sh }' "$1"
}

run_one() { # name np log args...
    local name=$1 np=$2 log=$3
    shift 3
    local cmd
    cmd="$(launcher "$np") -in $* -log $log"
    say "# $(date -u +%FT%TZ) $name np=$np load: $(uptime | sed 's/.*load average: //')"
    say "# cmd: $cmd"
    /usr/bin/time -f "%e %U %S" -o "$log.time" $cmd > "$log.stdout" 2>&1 || {
        echo "LIGGGHTS failed, see $log.stdout" >&2
        tail -20 "$log.stdout" >&2
        exit 1
    }
    say "# process wall/user/sys s: $(cat "$log.time")"
}

: > "$results"
version=$(liggghts -log none -h 2>/dev/null | head -1 || true)
say "# ${version:-LIGGGHTS not found}; Debian package liggghts $(dpkg-query -W -f '${Version}' liggghts 2>/dev/null || echo '?')"
say "# host: $(nproc) cores, $(lscpu | sed -n 's/^Model name: *//p'), $(mpirun --version 2>/dev/null | head -1)"

for scene in $SCENES; do
    case $scene in
    A)
        for rep in $(seq "$REPEAT"); do for np in $NPS; do
            log=$out/A_np${np}_r$rep.log
            run_one "A (cup filling)" "$np" "$log" in.fill -var out "$out" -var nrun "$A_NRUN" -var settle 1
            cp "$out/A_inserted.dump" "$out/A_inserted_np${np}_r$rep.dump"
            cp "$out/A_final.dump" "$out/A_final_np${np}_r$rep.dump"
            say "A np=$np rep=$rep timed (steps 2..$((A_NRUN + 1)), after the insertion step): $(loops "$log" 2 2)"
            say "A np=$np rep=$rep whole fill to settled (insertion step excluded): $(loops "$log" 2 0)"
            say "A np=$np rep=$rep $(grep -h '^SETTLED' "$log.stdout" || echo 'NOT SETTLED')"
            python3 bed.py cup "$out/A_final_np${np}_r$rep.dump" | sed "s/^/A np=$np rep=$rep bed /" | tee -a "$results"
        done; done
        ;;
    B)
        if [ "$B_PREP" = 1 ] || { [ "$B_PREP" = auto ] && [ ! -f "$out/B_settled.data" ]; }; then
            run_one "B prep (not timed)" 1 "$out/B_prep.log" in.box -var prep 1 -var out "$out"
            say "B prep $(grep -h '^PREP' "$out/B_prep.log.stdout")"
            python3 bed.py box "$out/B_settled.dump" | sed "s/^/B settled bed /" | tee -a "$results"
        fi
        for rep in $(seq "$REPEAT"); do for np in $NPS; do
            log=$out/B_np${np}_r$rep.log
            run_one "B (dense box)" "$np" "$log" in.box -var out "$out" -var data "$out/B_settled.data" -var nrun "$B_NRUN"
            cp "$out/B_final.dump" "$out/B_final_np${np}_r$rep.dump"
            say "B np=$np rep=$rep timed: $(loops "$log" 1 0)"
            say "B np=$np rep=$rep $(grep -h '^FINAL' "$log.stdout")"
            python3 bed.py box "$out/B_final_np${np}_r$rep.dump" | sed "s/^/B np=$np rep=$rep end /" | tee -a "$results"
        done; done
        ;;
    *) echo "unknown scene $scene" >&2; exit 2 ;;
    esac
done

say "# summary: particle-steps per second (wall clock of the timed loop), every repetition, best last"
for key in "A np=1 rep=[0-9]* timed" "A np=2 rep=[0-9]* timed" "A np=1 rep=[0-9]* whole" "A np=2 rep=[0-9]* whole" "B np=1 rep=[0-9]* timed" "B np=2 rep=[0-9]* timed"; do
    rates=$(grep -h "^$key" "$results" | sed -n 's/.* rate \([0-9.e+-]*\) .*/\1/p' | tr '\n' ' ' || true)
    [ -n "$rates" ] || continue
    best=$(echo "$rates" | tr ' ' '\n' | grep . | sort -g | tail -1)
    say "summary ${key/ rep=\[0-9\]\*/}: $rates best $best"
done
