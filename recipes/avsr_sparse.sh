#!/usr/bin/env bash
# Sparsity-aware fine-tuning of the shipped av model: one run per penalty weight,
# each evaluated at -10 dB on the unseen speakers (all 1464 clips) and measured for
# firing rate and energy.
#
#   bash recipes/avsr_sparse.sh [RUNS_DIR]        (default runs/sparse; LAMBDA 0, 2, 4, 8)
#   LAMBDAS=8 THRESHOLD_LR=3e-3 bash recipes/avsr_sparse.sh      (docs/akida.md: also 20 at 1e-2)
#
# Each run continues the shipped QAT model (navir_avsr/models/av.pt) for 4800 clips
# with the sparsity penalty (navir avsr train --sparsity LAMBDA: LAMBDA x the firing
# rate) on the av QAT stage's data and augmentation (recipes/avsr_models.sh, stage 5),
# activation ranges learned; with THRESHOLD_LR > 0 the thresholds (BN shifts) learn at
# that rate (--threshold-lr), and the run folder is sparse_<LAMBDA>_t<THRESHOLD_LR>.
# LAMBDA 0 is the control: the same fine-tuning without the penalty.
# Every stage resumes (--resume); a finished evaluation is not rerun.  The curve,
# the energy table and the mapping come from `python bench/sparsity.py report RUNS_DIR`
# (docs/akida.md).
set -euo pipefail

RUNS=${1:-runs/sparse}
THREADS=${THREADS:-1}
LAMBDAS=${LAMBDAS:-"0 2 4 8"}
THRESHOLD_LR=${THRESHOLD_LR:-0}
SPK=(--train-speakers 400 --voices wide --train-sentences 46)
FUSE_NOISE=(--noise machinery,babble,babble,white,pink --train-snrs=-20,-15,-10,-10,-5,-5,0,5,10)
SPEAKER_AUG=(--spec-norm band --tempo-p 0.5 --spec-aug 0.8 --mic-p 0.5)
command -v flite > /dev/null || { echo "the recipe's corpus needs flite: apt-get install flite" >&2; exit 1; }
mkdir -p "$RUNS"
export OMP_NUM_THREADS=$THREADS

for lam in $LAMBDAS; do
    name="sparse_$lam"
    [ "$THRESHOLD_LR" = 0 ] || name="${name}_t$THRESHOLD_LR"
    echo "[$(date +%T)] $name: train" | tee -a "$RUNS/stages.log"
    navir avsr train --out "$RUNS/$name" --threads "$THREADS" --no-progress --resume "${SPK[@]}" \
        --modality av --noise-train noisy --continue-from av --sparsity "$lam" --threshold-lr "$THRESHOLD_LR" \
        --epochs 1 --epoch-clips 4800 --lr 3e-4 --warmup 20 --range-lr 3e-2 --geom-p 0.8 "${SPEAKER_AUG[@]}" "${FUSE_NOISE[@]}" \
        --room-p 0.3 --video-fault-p 0.3 >> "$RUNS/$name.out" 2>&1
    if [ ! -s "$RUNS/$name/eval_m10.json" ]; then
        echo "[$(date +%T)] $name: eval" | tee -a "$RUNS/stages.log"
        navir avsr eval --model "$RUNS/$name/last.pt" --snr-db -10 "${SPK[@]}" --threads "$THREADS" --json \
            --no-progress > "$RUNS/$name/eval_m10.json.tmp"
        mv "$RUNS/$name/eval_m10.json.tmp" "$RUNS/$name/eval_m10.json"
    fi
    echo "[$(date +%T)] $name: done" | tee -a "$RUNS/stages.log"
done
