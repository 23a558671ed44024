#!/usr/bin/env bash
# The shipped recognizers (navir_avsr/models/{av,audio,video}.pt), from nothing.
#
#   bash recipes/avsr_models.sh [RUNS_DIR]        (default runs/avsr)
#
# Every stage is a plain `navir avsr train` and resumes where it stopped
# (--resume), so the script can be killed and run again.  Two stages run side
# by side with one torch thread each (2 cores); on a bigger machine raise
# THREADS.  The model cards name this script and record each stage's command,
# config and wall time.  Measured on the 2-core development machine: see
# docs/avsr/report.md.
#
# Recipe (why, in the notes of issue 3):
#   corpus    40 training speakers (the default corpus has 20): lip shapes and
#             voices of more speakers is what unseen-speaker accuracy needs.
#   audio     clean pre-training first: CTC on noisy-only audio from scratch
#             never left the blank plateau.
#   video     lip-appearance augmentation (--geom-p 0.8).
#   warp      --spec-aug: vocal-tract warp and SpecAugment masks of the log-mel
#             (unseen voices differ from the training ones mostly in formant scale).
#   av        both float encoders, then noisy training (80 % of clips mixed
#             with machinery noise at -15..0 dB), then QAT (8/4/4 + 4/4/4).
#   audio     the noisy-trained audio-only model, the paper's comparison row.
set -euo pipefail

RUNS=${1:-runs/avsr}
THREADS=${THREADS:-1}
SPK=(--train-speakers 40)
mkdir -p "$RUNS"
export OMP_NUM_THREADS=$THREADS

run_all() {  # run_all 'CMD1' 'CMD2' ...: side by side; fails if any fails (a bare `wait` would not)
    local pids=() p
    for c in "$@"; do eval "$c" & pids+=($!); done
    for p in "${pids[@]}"; do wait "$p"; done
}

train() {  # train NAME ARGS...: one resumable stage, its output in $RUNS/NAME.out
    local name=$1; shift
    local cmd=(navir avsr train --out "$RUNS/$name" --threads "$THREADS" --no-progress --resume "${SPK[@]}" "$@")
    echo "[$(date +%T)] $name: ${cmd[*]}" | tee -a "$RUNS/stages.log"
    "${cmd[@]}" >> "$RUNS/$name.out" 2>&1
    echo "[$(date +%T)] $name: done" | tee -a "$RUNS/stages.log"
}

navir corpus build "${SPK[@]}" --workers 2

# 1. single-modality float encoders, side by side
run_all "train audio_clean --modality audio --noise-train clean --epochs 3" \
        "train video_float --modality video --epochs 3 --geom-p 0.8"

# 2. audio-video: float on noise, then QAT; beside it the noisy audio-only model
run_all "train av_float --modality av --noise-train noisy --epochs 2 --lr 1e-3 --warmup 50 --geom-p 0.8 --spec-aug 0.8 \
            --init-encoders $RUNS/video_float/last.pt --init-encoders $RUNS/audio_clean/last.pt" \
        "train audio_noisy --modality audio --noise-train noisy --epochs 2 --lr 1e-3 --warmup 50 --spec-aug 0.8 \
            --init-encoders $RUNS/audio_clean/last.pt"

# 3. quantization-aware fine-tuning
run_all "train av_qat --modality av --noise-train noisy --qat --init $RUNS/av_float/last.pt --epochs 1 \
            --epoch-clips 3600 --lr 3e-4 --warmup 20 --geom-p 0.8 --spec-aug 0.8" \
        "train video_qat --modality video --qat --init $RUNS/video_float/last.pt --epochs 1 --epoch-clips 2400 \
            --lr 3e-4 --warmup 20 --geom-p 0.8"
train audio_qat --modality audio --noise-train noisy --qat --init "$RUNS/audio_noisy/last.pt" --epochs 1 \
    --epoch-clips 2400 --lr 3e-4 --warmup 20 --spec-aug 0.8

# 4. ship: fp16 weights + card with metrics measured on the shipped file (unseen speakers)
ship() {  # ship NAME STAGE...: the last stage's checkpoint, the wall time of all of them
    local name=$1; shift
    local logs=() cmds=()
    for s in "$@"; do
        logs+=(--log "$RUNS/$s/log.jsonl")
        cmds+=(--command "$(grep " $s: navir" "$RUNS/stages.log" | tail -n 1 | sed 's/^\[[^]]*\] [^:]*: //')")
    done
    python -m navir_avsr.ship "$RUNS/${*: -1}/last.pt" "$name" "${logs[@]}" "${cmds[@]}" \
        --recipe "bash recipes/avsr_models.sh $RUNS"
}
ship av audio_clean video_float av_float av_qat
ship video video_float video_qat
ship audio audio_clean audio_noisy audio_qat
