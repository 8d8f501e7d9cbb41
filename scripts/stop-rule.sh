#!/usr/bin/env bash
# The stop-rule measurement (BENCHMARKS.md, "Stop rule"): hover with the recipe's defaults,
# training seeds 1..N; per seed the evaluation that stopped training, its confirmation on
# independent episodes, and a 100-episode evaluation on unseen episodes (seed 1234), as JSON
# lines on stdout.
#
#   scripts/stop-rule.sh target/release/flyby out/ [N=8]
set -euo pipefail
bin=$(realpath "$1")
out=$2
n=${3:-8}
mkdir -p "$out"
cd "$out"
for s in $(seq 1 "$n"); do
  "$bin" train --task hover --seed "$s" --out "p$s.safetensors" --json > "train$s.json" 2> "train$s.err"
  "$bin" eval --policy "p$s.safetensors" --task hover --episodes 100 --seed 1234 --json > "eval$s.json"
  python3 - "$s" <<'PY'
import json, sys
s = sys.argv[1]
summary = json.loads(open(f"train{s}.json").read().strip().splitlines()[-1])
lines = [json.loads(l) for l in open(summary["metrics"]) if l.strip()]
evals = [l for l in lines if "eval_success_rate" in l]
looks = [(l["update"], l["eval_success_rate"], l["eval_confirm_success_rate"])
         for l in evals if "eval_confirm_success_rate" in l]
unseen = json.load(open(f"eval{s}.json"))
print(json.dumps({
    "seed": int(s),
    "train_wall_s": round(summary["wall_s"], 1),
    "samples": summary["steps"],
    "stopped_early": summary["stopped_early"],
    "evaluations": len(evals),
    "looks_at_or_above_stop": looks,
    "unseen_success": unseen["success_rate"],
    "unseen_position_rmse_m": unseen["position_rmse_m"],
}))
PY
done
