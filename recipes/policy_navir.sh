#!/usr/bin/env bash
# The shipped multi-task policy agents/policies/navir.{zip,json} (sb3:navir), from nothing.
#
#   bash recipes/policy_navir.sh [RUN_DIR]        (default runs/bc_navir)
#
# Behaviour cloning of agents.reactive.ReactiveExpert (the scripted expert's plans as a feedback law on
# the observation) into an SB3 SAC actor, with DAgger: 2000 expert episodes over every command (actions
# noised by N(0, 0.2), DART), then 3 iterations of 1000 episodes in which the learner acts and the
# expert labels. Commands are decoded by the shipped `av` recognizer from the clips of the recognizer's
# training speakers at -15..0 dB, so the policy learns to do what was decoded. Why this recipe:
# docs/baselines/README.md. It ran in about 25 minutes on one core of the 2-core development machine;
# the card records the command, the wall time and the held-out success.
#
# A BC run has no checkpoints: a killed run starts again (remove RUN_DIR first).
set -euo pipefail
cd "$(dirname "$0")/.."
out="${1:-runs/bc_navir}"
navir train-policy --algo bc --verbs move,pick,place,goto,rotate \
    --bc-episodes 2000 --bc-noise 0.2 --bc-augment 2 --dagger-iters 3 --dagger-episodes 1000 \
    --bc-steps 20000 --bc-net 256,256 --bc-max-steps 150 --eval-episodes 100 --out "$out"
mkdir -p agents/policies
cp "$out/policy.zip" agents/policies/navir.zip
cp "$out/policy.json" agents/policies/navir.json
echo "shipped sb3:navir from $out"
