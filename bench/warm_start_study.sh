#!/usr/bin/env bash
# The dose-response lead on a CPU with the warm start as part of the seed (issue 34): at traffic 1 and 4,
# every warm start its own network, trained until the baseline has stopped improving quickly, then baseline
# against outlier for 100 steps from each, crossed with two arm seeds, so that the report gives per pair the
# difference, the mean, a 95% interval over the independent warm starts, and how much of the spread the warm
# start causes and how much the arm's own seed.
#
#     bash bench/warm_start_study.sh                        # everything, resumable: rerun after a stop
#     WARM_STEPS=1000 bash bench/warm_start_study.sh        # skip the probe's choice of the warm-start length
#     PARALLEL=1 bash bench/warm_start_study.sh              # the densities side by side, cores shared out
#     CROSS_WARM_SEEDS=0,1,2 bash bench/warm_start_study.sh  # arm seeds after the first only from these
#
# The protocol is docs/results.md's dose-response study ("When does the outlier mask help?"): demo preset
# (160x64, batch 8, fp32 on a CPU), the full test split, warm starts are baselines from scratch (auto-mask
# warm-up 150, the demo's), arms 100 steps with --trainer.auto_mask_warmup_steps 0. What changes: one warm
# start per seed, and their length.
#
# 1. Probe (how long is "stopped improving quickly"): one warm start per density (seed 0) for PROBE_STEPS,
#    keeping its end-of-epoch checkpoints (~98 steps apart at batch 8); each is scored on the validation
#    split (not the test split the study reads). The warm-start length is the first checkpoint from which
#    the validation AbsRel falls by less than TOLERANCE % per 100 steps, measured over the next >= 300 steps
#    (three epochs, so one noisy checkpoint does not decide) and at every later checkpoint too; the longer of
#    the two densities', rounded up to 100. Still falling faster at the end: the script stops and says so.
#    Each checkpoint is ~310 MB: the probe keeps ~15 (~4.6 GB) until they are scored, then none.
# 2. Warm starts: seeds WARM_SEEDS at each density, WARM_STEPS steps each.
# 3. Arms, crossed: baseline and outlier, ARM_STEPS steps, every warm start x every seed of ARM_SEEDS
#    (dipe ablate --init-seeds); 5 warm starts x 2 arm seeds holds both the one-arm-seed-per-warm-start table
#    (arm seed 0) and a 3 x 2 block (warm starts 0-2). CROSS_WARM_SEEDS=0,1,2 runs only those: the second arm
#    seed from warm starts 0-2 alone (16 runs instead of 20); the variance split reads that 3 x 2 block.
# 4. The table over both densities (per pair, mean, interval, warm-start share), the warm starts' test
#    AbsRel, the machine and the wall time.
#
# Time on a 2-core AMD EPYC (Zen 3) at the first CPU study's speeds (1.3 s per warm-start step all in: 79 min
# for its 3600 steps; ~105 s per 100-step arm run with its evaluation: 8.7 min for five): probe 2 x 1500
# steps ~65 min + 30 validation scorings ~15 min; warm starts 10 x WARM_STEPS steps, ~3.6 h at 1000 (2.2 h at
# 600, 5.4 h at 1500); arms 40 runs ~70 min. About 6 hours at WARM_STEPS=1000.
set -euo pipefail

OUT=${OUT:-runs/warm_start_study}
TRAFFIC=${TRAFFIC:-1,4}
WARM_SEEDS=${WARM_SEEDS:-0,1,2,3,4}
ARM_SEEDS=${ARM_SEEDS:-0,1}
CROSS_WARM_SEEDS=${CROSS_WARM_SEEDS:-$WARM_SEEDS}  # the warm starts that get every arm seed; the rest get the first
PROBE_STEPS=${PROBE_STEPS:-1500}
ARM_STEPS=${ARM_STEPS:-100}
TOLERANCE=${TOLERANCE:-2}  # % of the validation AbsRel per 100 steps
WARM_STEPS=${WARM_STEPS:-}  # empty: the probe decides
PYTHON=${PYTHON:-python}
PARALLEL=${PARALLEL:-0}  # 1: one process per density at once, each with its share of the cores
COMMON=(--preset demo --device cpu --no-progress --eval-max-images 0 --data.batch_size 8)

IFS=, read -ra DENSITIES <<< "$TRAFFIC"
mkdir -p "$OUT"
start=$SECONDS
dipe() { "$PYTHON" -m dipe "$@"; }
if [[ "$PARALLEL" == 1 ]]; then
  cores=$(nproc)
  COMMON+=(--trainer.cpu_threads $(( cores / ${#DENSITIES[@]} > 0 ? cores / ${#DENSITIES[@]} : 1 )))
fi
# each density's command: in the background with PARALLEL=1 (its log in OUT/<stage>_traffic<x>.log), else now
pids=()
each() {
  local stage=$1; shift
  if [[ "$PARALLEL" == 1 ]]; then "$@" > "$OUT/${stage}_traffic$x.log" 2>&1 & pids+=($!); else "$@"; fi
}
# the background commands' end; one that failed stops the study (its log says why)
settle() {
  local failed=0
  for pid in "${pids[@]}"; do wait "$pid" || failed=1; done
  pids=()
  if (( failed )); then echo "a density's run failed: see $OUT/*_traffic*.log" >&2; exit 1; fi
}

# 1. the probe and its validation curve
if [[ -z "$WARM_STEPS" ]]; then
  for x in "${DENSITIES[@]}"; do
    probe="$OUT/probe/traffic$x"
    if [[ ! -f "$probe/curve.json" ]]; then
      dipe ablate "${COMMON[@]}" --minutes 240 --synth.traffic "$x" --variants baseline --seeds 0 \
        --steps "$PROBE_STEPS" --data "$OUT/data/traffic$x" --out "$probe" --trainer.keep_checkpoints all
      ckpts="$probe/baseline/seed0/train/checkpoints"
      for c in "$ckpts"/epoch=*-step=*.ckpt "$ckpts/last.ckpt"; do
        step=${c##*step=}; step=$((10#${step%.ckpt}))
        [[ "$c" == */last.ckpt ]] && step=$PROBE_STEPS
        [[ -f "$probe/val/step$step/metrics.json" ]] || dipe evaluate depth --checkpoint "$c" --dataset synth \
          --data "$OUT/data/traffic$x" --split val --out "$probe/val/step$step" > /dev/null
      done
      "$PYTHON" - "$probe" <<'EOF'
import json, pathlib, sys
probe = pathlib.Path(sys.argv[1])
curve = {int(p.parent.name[4:]): json.loads(p.read_text())["abs_rel"] for p in probe.glob("val/step*/metrics.json")}
(probe / "curve.json").write_text(json.dumps(dict(sorted(curve.items())), indent=1))
EOF
      rm -f "$ckpts"/*.ckpt  # scored; the probe is no warm start (a rerun reads curve.json)
    fi
  done
  WARM_STEPS=$("$PYTHON" - "$TOLERANCE" "$OUT"/probe/traffic*/curve.json <<'EOF'
import json, math, sys

tolerance, chosen = float(sys.argv[1]), []
for path in sys.argv[2:]:
    curve = sorted((int(s), a) for s, a in json.load(open(path)).items())
    # % of the validation AbsRel lost per 100 steps from each checkpoint to the first one >= 300 steps later
    rates = []
    for i, (s, a) in enumerate(curve):
        later = [(t, b) for t, b in curve[i + 1 :] if t >= s + 300]
        if later:
            t, b = later[0]
            rates.append((s, 100 * (a - b) / a * 100 / (t - s)))
    print(path, " ".join(f"{s}:{a:.4f}" for s, a in curve), "| %/100 steps:",
          " ".join(f"{s}:{r:+.1f}" for s, r in rates), file=sys.stderr)
    slow = [s for k, (s, _) in enumerate(rates) if all(r < tolerance for _, r in rates[k:])]
    if not slow:
        sys.exit(f"{path}: still improving by {rates[-1][1]:.1f}% per 100 steps at step {rates[-1][0]}; "
                 "raise PROBE_STEPS (or set WARM_STEPS)")
    chosen.append(slow[0])
print(100 * math.ceil(max(chosen) / 100))
EOF
)
  echo "warm starts: $WARM_STEPS steps (validation AbsRel falling by < $TOLERANCE% per 100 steps from there on)"
fi
echo "$WARM_STEPS" > "$OUT/warm_steps.txt"

# 2. a warm start per density and seed; 3. the arms from each, crossed with the arm seeds
for x in "${DENSITIES[@]}"; do
  each warm dipe ablate "${COMMON[@]}" --minutes 240 --synth.traffic "$x" --variants baseline \
    --seeds "$WARM_SEEDS" --steps "$WARM_STEPS" --data "$OUT/data/traffic$x" --out "$OUT/warm/traffic$x"
done
settle
IFS=, read -ra ARMS <<< "$ARM_SEEDS"
FIRST_ARM=${ARMS[0]}
OTHER_ARMS=$(IFS=,; echo "${ARMS[*]:1}")
# the first arm seed from every warm start, then the others from CROSS_WARM_SEEDS, into one folder
arms_of() {
  local x=$1 inits seeds
  for pass in first others; do
    if [[ $pass == first ]]; then inits=$WARM_SEEDS; seeds=$FIRST_ARM; else inits=$CROSS_WARM_SEEDS; seeds=$OTHER_ARMS; fi
    [[ -n "$seeds" ]] || continue
    dipe ablate "${COMMON[@]}" --minutes 60 --synth.traffic "$x" --variants baseline,outlier \
      --steps "$ARM_STEPS" --init-seeds "$inits" --seeds "$seeds" \
      --init "$OUT/warm/traffic$x/baseline/seed{init_seed}/train/checkpoints/last.ckpt" \
      --data "$OUT/data/traffic$x" --trainer.auto_mask_warmup_steps 0 --drop-checkpoints --out "$OUT/arms/traffic$x"
  done
}
for x in "${DENSITIES[@]}"; do
  each arms arms_of "$x"
done
settle

# 4. the table over both densities, the warm starts, the machine and the time
"$PYTHON" - "$OUT" "$((SECONDS - start))" <<'EOF'
import json, pathlib, statistics, sys

from dipe.apps.pipeline.dose_response import dose_response, dose_response_table
from dipe.apps.pipeline.results import VariantResult
from dipe.report.document import table_markdown
from dipe.system import describe_machine

out, wall = pathlib.Path(sys.argv[1]), int(sys.argv[2])
studies = {}
for folder in sorted(out.glob("arms/traffic*")):
    runs = [VariantResult.from_dict(json.loads(p.read_text())) for p in sorted(folder.glob("*/init*/seed*/result.json"))]
    studies[float(folder.name[7:])] = runs
for folder in sorted(out.glob("warm/traffic*")):
    starts = [json.loads(p.read_text()) for p in sorted(folder.glob("baseline/seed*/result.json"))]
    values = [r["depth"]["all"]["abs_rel"] for r in starts]
    print(f"warm starts at {folder.name}: test AbsRel " + " / ".join(f"{v:.3f}" for v in values)
          + f" (mean {statistics.mean(values):.3f}), {starts[0]['global_step']} steps each")
print(table_markdown(dose_response_table(dose_response(studies))))
print(f"\nmachine: {describe_machine()}; this run of the script: {wall / 3600:.1f} h of wall time")
EOF
