#!/usr/bin/env bash
# The recognizers of the second design of the ear (issue 25, docs/avsr/ear.md): features that stream,
# a spectrogram encoder sized by the chip, an av model whose fusion head weighs its streams.
#
#   ALPHA_SPEC=0.5 bash recipes/avsr_ear.sh [RUNS_DIR]        (default runs/avsr_ear)
#
# Every stage is a plain, resumable `navir avsr train` (kill the script and run it again; a stage that
# finished is skipped by its own --resume).  Two stages run side by side where they are independent,
# one torch thread each (THREADS to change it).  Each stage's command goes to RUNS/stages.log, which
# `navir avsr ship` reads into the model cards.
#
#   corpus    1200 training voices of the `wide` set x 24 sentences (recipes/avsr_capacity.sh's)
#   features  --spec-norm sliding --frame-norm sliding (docs/avsr/ear.md): the windows stream
#   speaker   tempo, vocal-tract warp + SpecAugment, microphones, rooms; lossy codecs (--codec-p) from
#             audio_more on
#   audio     clean pre-training (2 + 1 epochs), then noisy (60 %, then 70 % of clips), then QAT
#   video     lip-appearance augmentation, 2 + 1 epochs, then QAT
#   av        a fusion head (--fusion) over both encoders, its audio and video heads started from the
#             audio and video models; noise, camera faults, lost lips and microphone faults, so its
#             gate learns which stream to trust; then QAT with a ramped sparsity penalty
#   chatter   from audio_noisy_more, video_qat and av_fusion on, 15 % of the clips are sentences outside
#             the commands (--chatter-p): the models grow the filler token and learn to reject them
#   ALPHA_SPEC  the spectrogram encoder's width, chosen on docs/avsr/capacity.md (default 0.5)
set -euo pipefail

RUNS=${1:-runs/avsr_ear}
THREADS=${THREADS:-1}
ALPHA_SPEC=${ALPHA_SPEC:-0.5}
SPK=(--train-speakers 1200 --voices wide --train-sentences 24)
FEAT=(--spec-norm sliding --frame-norm sliding)
CLEAN_AUG=(--tempo-p 0.5 --spec-aug 0.8 --mic-p 0.5)
SPEAKER_AUG=("${CLEAN_AUG[@]}" --codec-p 0.2)
NOISE=(--noise machinery,babble,white,pink --train-snrs=-15,-10,-5,0,5,10)
HARD_NOISE=(--noise machinery,babble,babble,white,pink --train-snrs=-20,-15,-10,-10,-5,-5,0,5,10)
LOSS=(--video-fault-p 0.3 --video-loss-p 0.15 --audio-fault-p 0.15)
CHATTER=(--chatter-p 0.15)
command -v flite > /dev/null || { echo "the recipe's corpus needs flite: apt-get install flite" >&2; exit 1; }
mkdir -p "$RUNS"
export OMP_NUM_THREADS=$THREADS

source "$(dirname "$0")/stages.sh"

navir corpus build "${SPK[@]}" --workers 2

# 1. single-stream float encoders
# audio_clean is recipes/avsr_capacity.sh's stage at the same width, command for command: link that run
# here (ln -s CAPACITY_RUNS/audio_a$ALPHA_SPEC RUNS/audio_clean) and its --resume finds it done.
run_all "train audio_clean --modality audio --noise-train clean --epochs 2 --alpha-spec $ALPHA_SPEC ${FEAT[*]} \
            ${CLEAN_AUG[*]} --room-p 0.2" \
        "train video_float --modality video --epochs 2 ${FEAT[*]} --geom-p 0.8 --tempo-p 0.5"
run_all "train audio_more --modality audio --noise-train clean --continue-from $RUNS/audio_clean/last.pt --epochs 1 \
            --seed 1 --lr 1e-3 --warmup 50 ${SPEAKER_AUG[*]} --room-p 0.2" \
        "train video_more --modality video --continue-from $RUNS/video_float/last.pt --epochs 1 --seed 1 --lr 1e-3 \
            --warmup 50 --geom-p 0.8 --tempo-p 0.5"

# 2. the noisy audio model ‖ the video QAT
run_all "train audio_noisy --modality audio --noise-train noisy --continue-from $RUNS/audio_more/last.pt --epochs 1 \
            --lr 5e-4 --warmup 50 --aug-ratio 0.6 ${SPEAKER_AUG[*]} ${NOISE[*]} --room-p 0.3 && \
         train audio_noisy_more --modality audio --noise-train noisy --continue-from $RUNS/audio_noisy/last.pt \
            --epochs 1 --seed 3 --lr 3e-4 --warmup 50 --aug-ratio 0.7 ${SPEAKER_AUG[*]} ${HARD_NOISE[*]} --room-p 0.3 \
            ${CHATTER[*]}" \
        "train video_qat --modality video --qat --init $RUNS/video_more/last.pt --epochs 1 --epoch-clips 7200 \
            --lr 3e-4 --warmup 20 --geom-p 0.8 --tempo-p 0.5 --range-lr 3e-2 ${CHATTER[*]}"

# 3. av with a fusion head from both float models (encoders and heads) ‖ the audio QAT
run_all "train av_fusion --modality av --fusion --noise-train noisy --epochs 1 --alpha-spec $ALPHA_SPEC \
            ${FEAT[*]} --lr 1e-3 --warmup 50 --geom-p 0.8 ${SPEAKER_AUG[*]} ${NOISE[*]} --room-p 0.3 ${LOSS[*]} \
            ${CHATTER[*]} --init-encoders $RUNS/video_more/last.pt --init-encoders $RUNS/audio_noisy_more/last.pt && \
         train av_fusion_hard --modality av --noise-train noisy --continue-from $RUNS/av_fusion/last.pt --epochs 1 \
            --epoch-clips 14400 --seed 2 --lr 5e-4 --warmup 50 --geom-p 0.8 ${SPEAKER_AUG[*]} ${HARD_NOISE[*]} \
            --room-p 0.3 ${LOSS[*]} ${CHATTER[*]}" \
        "train audio_qat --modality audio --noise-train noisy --qat --init $RUNS/audio_noisy_more/last.pt --epochs 1 \
            --epoch-clips 7200 --lr 3e-4 --warmup 20 --aug-ratio 0.6 --range-lr 3e-2 ${SPEAKER_AUG[*]} ${NOISE[*]} \
            --room-p 0.3 ${CHATTER[*]}"

# 4. the av QAT, sparser as it goes (the penalty ramps up over its first half)
THREADS=2 train av_qat --modality av --noise-train noisy --qat --init "$RUNS/av_fusion_hard/last.pt" --epochs 1 \
    --epoch-clips 9600 --lr 3e-4 --warmup 20 --geom-p 0.8 --range-lr 3e-2 --sparsity 4 --sparsity-ramp 600 \
    --threshold-lr 1e-3 "${SPEAKER_AUG[@]}" "${HARD_NOISE[@]}" --room-p 0.3 "${LOSS[@]}" "${CHATTER[@]}"

# 5. ship: the file + card with metrics measured on it
RECIPE="ALPHA_SPEC=$ALPHA_SPEC bash recipes/avsr_ear.sh $RUNS"
ship av audio_clean audio_more audio_noisy audio_noisy_more video_float video_more av_fusion av_fusion_hard av_qat
ship video video_float video_more video_qat
ship audio audio_clean audio_more audio_noisy audio_noisy_more audio_qat
