#!/usr/bin/env bash
# The spectrogram encoder's size against accuracy (issue 25): audio-only float models of several
# AkidaNet widths, trained alike, for the curve of accuracy against NPs and milliseconds in
# docs/avsr/capacity.md.
#
#   bash recipes/avsr_capacity.sh [RUNS_DIR]        (default runs/avsr_capacity)
#
# Every stage is a plain, resumable `navir avsr train` (kill it and run the script again).
# One torch thread (THREADS to change it).  What each run shares:
#   corpus    1200 training speakers of the `wide` voice set, 24 sentences each (28 800 clips):
#             more voices than the shipped recipe's 400, fewer sentences per voice.
#   features  --spec-norm sliding --frame-norm sliding: band means and scale from the last 3 s,
#             so that the windows can be computed while the operator speaks.
#   speaker   tempo, vocal-tract warp + SpecAugment, microphones, rooms (as recipes/avsr_models.sh).
#   schedule  clean speech, 2 epochs, the trainer's defaults otherwise.
# Stages, in the order they run:
#   audio_a0.25_band   the control: the shipped width with the shipped per-clip band normalisation
#   audio_a0.25        the shipped width (alpha 0.25), sliding normalisation
#   audio_a0.5, audio_a0.75   wider encoders (ALPHAS to change the list)
set -euo pipefail

RUNS=${1:-runs/avsr_capacity}
THREADS=${THREADS:-1}
ALPHAS=${ALPHAS:-0.25 0.5 0.75}
SPK=(--train-speakers 1200 --voices wide --train-sentences 24)
AUG=(--tempo-p 0.5 --spec-aug 0.8 --mic-p 0.5 --room-p 0.2)
command -v flite > /dev/null || { echo "the corpus needs flite: apt-get install flite" >&2; exit 1; }
mkdir -p "$RUNS"
export OMP_NUM_THREADS=$THREADS

source "$(dirname "$0")/stages.sh"

navir corpus build "${SPK[@]}" --workers "$THREADS"
train audio_a0.25_band --modality audio --noise-train clean --epochs 2 --alpha-spec 0.25 --spec-norm band "${AUG[@]}"
for alpha in $ALPHAS; do
    train "audio_a$alpha" --modality audio --noise-train clean --epochs 2 --alpha-spec "$alpha" \
        --spec-norm sliding --frame-norm sliding "${AUG[@]}"
done
