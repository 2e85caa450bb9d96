#!/usr/bin/env bash
# Reproduce the bundled tiny planner and grounding policy (ventura_viz/models/) from scratch:
# sample-world data (contrastive object-goal scenes + every other task), ground-truth masks,
# a `ventura` export, the two training runs, and half-precision packing. Run from the repository
# root after `make setup`. About 1.8 hours on 2 CPU cores; DATA defaults to ./train_data.
set -euo pipefail
V=.venv/bin/ventura-viz
DATA=${DATA:-train_data}
STEPS=${STEPS:-8000}
ROUNDS=${ROUNDS:-1}
GUIDANCE=${GUIDANCE:-5}   # the classifier-free guidance the planner is validated and served with
mkdir -p "$DATA"
# 1. Episodes. Each object-goal "choice" scene has 2 or 3 goal objects of different kinds, 4-8 m
#    ahead, and is rendered once per object, naming each in turn. Only the first 1.4 s are
#    recorded, while the robot still stands at the start: the same images with different
#    instructions and paths, which is what teaches the planner to read the instruction.
[ -f "$DATA/choice2/episodes.json" ] || $V sample --out "$DATA/choice2" --episodes 500 \
    --seed 41 --width 160 --height 120 --jobs 2 --tasks object_goal --goal-choices 2 \
    --max-duration 1.4
[ -f "$DATA/choice3/episodes.json" ] || $V sample --out "$DATA/choice3" --episodes 150 \
    --seed 43 --width 160 --height 120 --jobs 2 --tasks object_goal --goal-choices 3 \
    --max-duration 1.4
[ -f "$DATA/mixed_eps/episodes.json" ] || $V sample --out "$DATA/mixed_eps" --episodes 70 \
    --seed 23 --width 160 --height 120 --jobs 2 --tasks task_agnostic object_goal \
    obstacle_avoidance terrain_preference spatial terrain_preference spatial
# 2. Labels: the ground-truth masks, seed captions and paraphrases are what training uses; the
#    geometric tracker is the fastest way through the auto-labeller.
$V autolabel "$DATA/choice2" "$DATA/choice3" "$DATA/mixed_eps" --workspace "$DATA/ws" \
    --tracker geometric --jobs 2
# 3. Export (ground-truth masks, every 3rd frame, split by recording).
[ -d "$DATA/export" ] || $V export --workspace "$DATA/ws" --out "$DATA/export" \
    --mask-source ground_truth --status unreviewed accepted --stride 3 --split 0.9 0.1 0
# 4. Planner: the VAE stage and a first UNet run, then ROUNDS fine-tuning rounds from it (a
#    fresh schedule from lr 5e-4, another data order each). Instruction following kept climbing
#    after the loss flattened: 0.78 of 160 held-out instructions after the first run, 0.93 after
#    one round, 0.96 after two - but the second round cost the other tasks (val mask IoU on
#    spatial instructions 0.58 -> 0.44), so the bundled planner is one round. Each stage is
#    skipped when its folder is complete, so an interrupted run picks up where it stopped.
CONTRAST="--batch-size 8 --contrast-weight 5 --contrast-fraction 0.5"
[ -f "$DATA/planner_r0/planner_config.json" ] || $V train planner --data "$DATA/export" \
    --out "$DATA/planner_r0" --steps "$STEPS" --vae-steps 6000 --vae-crop 48 64 --lr 1e-3 \
    $CONTRAST --val-every 2000
PREV="$DATA/planner_r0"
for ROUND in $(seq 1 "$ROUNDS"); do
    OUT="$DATA/planner_r$ROUND"
    [ -f "$OUT/planner_config.json" ] || $V train planner --data "$DATA/export" --out "$OUT" \
        --init-from "$PREV" --steps "$STEPS" --lr 5e-4 $CONTRAST --val-every 4000 --seed "$ROUND"
    PREV="$OUT"
done
# The grounding policy learns from plans made the way the system serves them: at the guidance
# the planner is packed with (GUIDANCE), 4 steps.
$V train grounding --data "$DATA/export" --out "$DATA/grounding" --planner "$PREV" \
    --planner-guidance "$GUIDANCE" --steps 4000 --max-samples 2700
# 5. Half precision into ventura_viz/models/.
.venv/bin/ventura-viz pack-models "$PREV" "$DATA/grounding" --guidance "$GUIDANCE"
