#!/usr/bin/env bash
# The GPU benchmark of the paper scenes, in one call of under 10 minutes (docs/gpu.md).
#
#   bash tools/gpu_bench.sh                  # on the GPU machine: carry [".whl"], timeout 600 s
#   bash tools/gpu_bench.sh --arch cpu --res 10 --res-big 10 --res-huge 12 --t-end 0.05   # a dry run here
#
# 1. Installs the wheels in .whl/ (taichi 1.7.4 cp312, dill, meshio) with pip --no-index into
#    a --target folder, unless taichi, meshio and dill already import (--install forces it);
#    a numpy wheel in .whl/ is used only where numpy does not import.
# 2. Prints nvidia-smi and the arch Taichi picks for the asked --arch.
# 3. Runs, each in a fresh process under its own time limit (SIGINT at the limit, so the run
#    still writes its summary.json, "failed" with how far it got), capped by what is left of
#    the whole --budget:
#      1. slump test, Bingham, --res N (50) to 0.8 s        limit 110 s
#      2. slump test, Bingham, --res-big M (2N = 100) to 0.8 s   limit 170 s
#      3. falling sphere, Bingham, --res-big M (100) to 0.4 s    limit 110 s
#      4. slump test, Bingham, --res-huge K (128) to 0.8 s       limit 170 s
#    (frames every t_end / 8, as tools/bench_scenes.py; no surface frames where PyVista is
#    missing: the runner skips them by itself).
# 4. Writes into the output folder ($OUT, else --out, else out/gpu_bench), flat, 7 files
#    (the device tool brings back 8 at most): gpu_bench.md (the table,
#    tools/gpu_bench_table.py), gpu_bench.log (all of this script's output), per run
#    NAME.summary.json, and histories.tar with every run's NAME.history.csv.
#
# Options: --arch gpu|cpu (gpu), --res N (50), --res-big M (2N), --res-huge K (128),
# --t-end T (the paper's: 0.8 s slump, 0.4 s sphere), --limits "L1 L2 L3 L4" (s;
# "110 170 110 170"), --budget S (580: the
# whole script, install and table included), --out DIR, --install. PYTHON: the interpreter
# (python3).

set -u
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-python3}"
ARCH=gpu
RES=50
RES_BIG=""
RES_HUGE=128
T_END=""
LIMITS="110 170 110 170"
BUDGET=580
OUTDIR="${OUT:-}"
FORCE_INSTALL=0

while [ $# -gt 0 ]; do
    case "$1" in
        --arch) ARCH="$2"; shift 2 ;;
        --res) RES="$2"; shift 2 ;;
        --res-big) RES_BIG="$2"; shift 2 ;;
        --res-huge) RES_HUGE="$2"; shift 2 ;;
        --t-end) T_END="$2"; shift 2 ;;
        --limits) LIMITS="$2"; shift 2 ;;
        --budget) BUDGET="$2"; shift 2 ;;
        --out) OUTDIR="$2"; shift 2 ;;
        --install) FORCE_INSTALL=1; shift ;;
        -h|--help) sed -n '2,30p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "error: unknown option $1 (see --help)" >&2; exit 2 ;;
    esac
done
case "$ARCH" in gpu|cpu) ;; *) echo "error: --arch must be gpu or cpu" >&2; exit 2 ;; esac
[ -n "$RES_BIG" ] || RES_BIG=$((2 * RES))
[ -n "$OUTDIR" ] || OUTDIR="$ROOT/out/gpu_bench"
mkdir -p "$OUTDIR"
OUTDIR="$(cd "$OUTDIR" && pwd)"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/gpu_bench.XXXXXX")"
SITE="$WORK/site"
read -r LIM1 LIM2 LIM3 LIM4 <<<"$LIMITS"
[ -n "${LIM4:-}" ] || LIM4=$LIM2

main() {
    export PYTHONUNBUFFERED=1
    cd "$ROOT"
    echo "== gpu_bench: arch $ARCH, res $RES / $RES_BIG, budget $BUDGET s, out $OUTDIR, work $WORK"
    date -u +"%Y-%m-%d %H:%M:%S UTC"
    git rev-parse --short HEAD 2>/dev/null | sed 's/^/commit /'

    echo "== install"
    if [ "$FORCE_INSTALL" = 0 ] && "$PY" -c "import taichi, meshio, dill" 2>/dev/null; then
        echo "taichi, meshio and dill import: install skipped"
    else
        local wheels=()
        local w
        for w in "$ROOT"/.whl/*.whl; do
            [ -e "$w" ] || continue
            case "$(basename "$w")" in
                numpy-*) "$PY" -c "import numpy" 2>/dev/null && continue ;;
            esac
            wheels+=("$w")
        done
        if [ ${#wheels[@]} = 0 ]; then
            echo "error: no wheels in .whl/ (carry [\".whl\"]; docs/gpu.md)"; return 3
        fi
        "$PY" -c "import numpy" 2>/dev/null || ls "$ROOT"/.whl/numpy-*.whl >/dev/null 2>&1 || {
            echo "error: numpy does not import and .whl/ has no numpy wheel (docs/gpu.md)"; return 3; }
        printf '  %s\n' "${wheels[@]##*/}"
        local t0=$SECONDS
        "$PY" -m pip install -q --no-index --no-deps --no-cache-dir --upgrade \
            --target "$SITE" "${wheels[@]}" || { echo "error: pip install failed"; return 3; }
        export PYTHONPATH="$SITE${PYTHONPATH:+:$PYTHONPATH}"
        echo "installed into $SITE in $((SECONDS - t0)) s"
    fi
    "$PY" -c "import taichi, meshio, dill, numpy, rich, colorama" || {
        echo "error: a package the scenes need does not import (above)"; return 3; }

    echo "== device"
    if command -v nvidia-smi >/dev/null; then
        nvidia-smi
    else
        echo "nvidia-smi: not found"
    fi
    "$PY" - "$ARCH" "$WORK/env.json" <<'EOF' || { echo "error: Taichi did not start"; return 3; }
import json, os, platform, subprocess, sys, time
arch, path = sys.argv[1:3]
env = {"python": platform.python_version(), "date": time.strftime("%Y-%m-%d", time.gmtime())}
try:
    q = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total",
                        "--format=csv,noheader"], capture_output=True, text=True, timeout=30)
    if q.returncode == 0 and q.stdout.strip():
        name, driver, mem = [x.strip() for x in q.stdout.strip().splitlines()[0].split(",")]
        env.update(gpu=f"{name}, {mem}", driver=driver)
except (OSError, subprocess.SubprocessError):
    pass
cache = os.path.expanduser(os.environ.get("TAICHI_VP_CACHE") or "~/.cache/taichi")
env["cache"] = ("warm (" + cache + " exists)" if os.path.isdir(cache)
                else "cold at the first run (" + cache + " absent)")
import importlib.util
env["surfaces"] = ("written (pyvista is installed)" if importlib.util.find_spec("pyvista")
                   else "skipped (no pyvista: the run skips them itself)")
import taichi as ti
t0 = time.perf_counter()
ti.init(arch=getattr(ti, arch), log_level=ti.WARN)
picked = str(ti.lang.impl.current_cfg().arch).split(".")[-1]
env["taichi"] = ".".join(str(v) for v in ti.__version__)
env["arch"] = picked
env["asked"] = arch
print(f"taichi {env['taichi']}: --arch {arch} runs on {picked} "
      f"(ti.init {time.perf_counter() - t0:.1f} s); GPU: {env.get('gpu', '-')}")
if arch == "gpu" and picked in ("x64", "arm64"):
    print("warning: Taichi fell back to the CPU: the runs below are CPU runs")
with open(path, "w") as f:
    json.dump(env, f, indent=2)
EOF

    echo "== runs"
    local runs="$WORK/runs.tsv"
    printf 'name\tscene\tfluid\tres\tt_end\tlimit_s\trc\tsummary\thistory\tnote\n' >"$runs"
    local ts="${T_END:-0.8}" tp="${T_END:-0.4}"
    local spec
    for spec in "1 slump $RES $ts $LIM1" "2 slump $RES_BIG $ts $LIM2" \
                "3 sphere $RES_BIG $tp $LIM3" "4 slump $RES_HUGE $ts $LIM4"; do
        local k scene res tend lim
        read -r k scene res tend lim <<<"$spec"
        local name="${k}_${scene}_bingham_r${res}"
        local left=$((BUDGET - SECONDS - 15))
        [ "$lim" -le "$left" ] || lim=$left
        if [ "$lim" -lt 10 ]; then
            echo "-- $name: skipped, ${left} s of the budget left"
            printf '%s\t%s\tbingham\t%s\t%s\t%s\t\t\t\tskipped: budget spent\n' \
                "$name" "$scene" "$res" "$tend" "$lim" >>"$runs"
            continue
        fi
        local fdt
        fdt=$("$PY" -c "print($tend / 8)")
        echo "-- $name: $scene bingham res $res to $tend s, limit $lim s ($(date -u +%H:%M:%S))"
        local t0=$SECONDS
        timeout -s INT -k 20 "$lim" "$PY" tools/gpu_bench_scene.py "$scene" --fluid bingham \
            --res "$res" --t-end "$tend" --frame-dt "$fdt" --arch "$ARCH" --quiet \
            --out "$WORK/$name"
        local rc=$?
        local sum="" hist=""
        if [ -f "$WORK/$name/summary.json" ]; then
            cp "$WORK/$name/summary.json" "$OUTDIR/$name.summary.json"
            sum="$OUTDIR/$name.summary.json"
        fi
        if [ -f "$WORK/$name/history.csv" ]; then
            mkdir -p "$WORK/histories"
            cp "$WORK/$name/history.csv" "$WORK/histories/$name.history.csv"
            hist="$WORK/histories/$name.history.csv"
        fi
        echo "   rc $rc in $((SECONDS - t0)) s"
        printf '%s\t%s\tbingham\t%s\t%s\t%s\t%s\t%s\t%s\t\n' \
            "$name" "$scene" "$res" "$tend" "$lim" "$rc" "$sum" "$hist" >>"$runs"
    done

    echo "== table ($OUTDIR/gpu_bench.md)"
    "$PY" tools/gpu_bench_table.py --runs "$runs" --env "$WORK/env.json" \
        --out "$OUTDIR/gpu_bench.md"
    [ -d "$WORK/histories" ] && tar -cf "$OUTDIR/histories.tar" -C "$WORK/histories" .
    echo "== done in $SECONDS s"
}

set -o pipefail
main 2>&1 | tee "$OUTDIR/gpu_bench.log"
