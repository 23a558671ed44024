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
# Recipe (why: docs/avsr/recipe.md):
#   corpus    400 training speakers of the `wide` voice set (espeak-ng at wider
#             pitch and tempo, and flite's recorded voices for a quarter of them),
#             46 sentences each: many voices, not many sentences per voice, is
#             what unseen-voice accuracy needs.  Festival never enters training:
#             it is the held-out engine of bench/heldout_engine.py.
#   features  --spec-norm band: each mel band's mean removed per clip, so a
#             microphone's or a synthesizer's fixed colouring cancels.
#   speaker   tempo changes with pitch kept, vocal-tract warp + SpecAugment,
#             random microphones (EQ, tilt, band limits), room reverberation.
#   noise     machinery, multi-talker babble, white and pink, -15..+10 dB.
#   audio     clean pre-training first (CTC on noisy-only audio from scratch never
#             left the blank plateau), three epochs; then two noisy epochs continued
#             with its head (60 %, then 70 % of clips noisy, the second at a lower rate
#             with -10 and -5 dB drawn twice as often).
#   video     lip-appearance augmentation (--geom-p 0.8).
#   warp      --spec-aug: vocal-tract warp and SpecAugment masks of the log-mel
#             (unseen voices differ from the training ones mostly in formant scale).
#   av        both float encoders, then noisy training (80 % of clips mixed
#             with that noise) with camera faults, then a fusion run on harder
#             noise (twice the babble, down to -20 dB) so that it leans on the lips
#             when the audio is another talker's.
#   QAT       8/4/4 + 4/4/4, activation ranges calibrated, then learned with the
#             weights (--range-lr): with the ranges fixed the video model lost 7
#             points to quantization on 2400 clips (96 -> 89 %), with them learned
#             none (docs/avsr/recipe.md).
#   audio     the noisy-trained audio-only model, the paper's comparison row.
set -euo pipefail

RUNS=${1:-runs/avsr}
THREADS=${THREADS:-1}
SPK=(--train-speakers 400 --voices wide --train-sentences 46)
NOISE=(--noise machinery,babble,white,pink --train-snrs=-15,-10,-5,0,5,10)
FUSE_NOISE=(--noise machinery,babble,babble,white,pink --train-snrs=-20,-15,-10,-10,-5,-5,0,5,10)
AUDIO_NOISE=(--noise machinery,babble,white,pink --train-snrs=-15,-10,-10,-5,-5,0,5,10)
SPEAKER_AUG=(--spec-norm band --tempo-p 0.5 --spec-aug 0.8 --mic-p 0.5)
command -v flite > /dev/null || { echo "the recipe's corpus needs flite: apt-get install flite" >&2; exit 1; }
mkdir -p "$RUNS"
export OMP_NUM_THREADS=$THREADS

source "$(dirname "$0")/stages.sh"

navir corpus build "${SPK[@]}" --workers 2

# 1. single-modality float encoders, side by side (audio: clean speech, rooms and microphones)
run_all "train audio_clean --modality audio --noise-train clean --epochs 2 ${SPEAKER_AUG[*]} --room-p 0.2" \
        "train video_float --modality video --epochs 2 --geom-p 0.8 --tempo-p 0.5"

# 2. a third clean audio epoch ‖ a third video one (another draw of the clips, a fresh cosine schedule)
run_all "train audio_more --modality audio --noise-train clean --continue-from $RUNS/audio_clean/last.pt --epochs 1 \
            --seed 1 --lr 1e-3 --warmup 50 ${SPEAKER_AUG[*]} --room-p 0.2" \
        "train video_more --modality video --continue-from $RUNS/video_float/last.pt --epochs 1 --seed 1 --lr 1e-3 \
            --warmup 50 --geom-p 0.8 --tempo-p 0.5"

# 3. av from both float encoders on noise (camera faults teach it to lean on the audio when the lips
#    fail) ‖ the noisy audio model, continued from the clean one with its head (60 % of clips noisy, so
#    it keeps its clean accuracy), then a second noisy epoch at a lower rate, -10 and -5 dB twice as often
run_all "train av_float --modality av --noise-train noisy --epochs 1 --epoch-clips 9600 --lr 1e-3 --warmup 50 --geom-p 0.8 \
            ${SPEAKER_AUG[*]} ${NOISE[*]} --room-p 0.3 --video-fault-p 0.3 \
            --init-encoders $RUNS/video_more/last.pt --init-encoders $RUNS/audio_more/last.pt" \
        "train audio_noisy --modality audio --noise-train noisy --continue-from $RUNS/audio_more/last.pt --epochs 1 \
            --lr 5e-4 --warmup 50 --aug-ratio 0.6 ${SPEAKER_AUG[*]} ${NOISE[*]} --room-p 0.3 && \
         train audio_noisy_more --modality audio --noise-train noisy --continue-from $RUNS/audio_noisy/last.pt \
            --epochs 1 --seed 3 --lr 3e-4 --warmup 50 --aug-ratio 0.7 ${SPEAKER_AUG[*]} ${AUDIO_NOISE[*]} --room-p 0.3"

# 4. a second av float run (another draw of 14400 clips: the first one stops short of video alone)
#    ‖ the video QAT, then the audio QAT
run_all "train av_more --modality av --noise-train noisy --continue-from $RUNS/av_float/last.pt --epochs 1 \
            --epoch-clips 14400 --seed 1 --lr 1e-3 --warmup 50 --geom-p 0.8 ${SPEAKER_AUG[*]} ${NOISE[*]} \
            --room-p 0.3 --video-fault-p 0.3" \
        "train video_qat --modality video --qat --init $RUNS/video_more/last.pt --epochs 1 --epoch-clips 7200 \
            --lr 3e-4 --warmup 20 --geom-p 0.8 --tempo-p 0.5 --range-lr 3e-2 && \
         train audio_qat --modality audio --noise-train noisy --qat --init $RUNS/audio_noisy_more/last.pt --epochs 1 \
            --epoch-clips 7200 --lr 3e-4 --warmup 20 --aug-ratio 0.6 --range-lr 3e-2 ${SPEAKER_AUG[*]} ${NOISE[*]} \
            --room-p 0.3"

# 4b. av: a fusion run on harder noise (twice the babble, down to -20 dB)
train av_fuse --modality av --noise-train noisy --continue-from "$RUNS/av_more/last.pt" --epochs 1 \
    --epoch-clips 9600 --seed 2 --lr 5e-4 --warmup 50 --geom-p 0.8 "${SPEAKER_AUG[@]}" "${FUSE_NOISE[@]}" \
    --room-p 0.3 --video-fault-p 0.3

# 5. the av QAT, alone on both cores
THREADS=2 train av_qat --modality av --noise-train noisy --qat --init "$RUNS/av_fuse/last.pt" --epochs 1 \
    --epoch-clips 7200 --lr 3e-4 --warmup 20 --geom-p 0.8 --range-lr 3e-2 "${SPEAKER_AUG[@]}" "${FUSE_NOISE[@]}" \
    --room-p 0.3 --video-fault-p 0.3

# 6. ship: the file (QAT models keep fp32 weights) + card with metrics measured on it (unseen speakers)
RECIPE="bash recipes/avsr_models.sh $RUNS"
ship av audio_clean audio_more video_float video_more av_float av_more av_fuse av_qat
ship video video_float video_more video_qat
ship audio audio_clean audio_more audio_noisy audio_noisy_more audio_qat
