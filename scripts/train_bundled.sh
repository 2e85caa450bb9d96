#!/usr/bin/env bash
# Reproduce the bundled tiny planner and grounding policy (ventura_viz/models/) from scratch:
# sample-world data (contrastive object-goal scenes + every other task), ground-truth masks,
# a `ventura` export, the training runs, and half-precision packing. Run from the repository
# root after `make setup`. About 2.5 hours on 2 CPU cores; DATA defaults to ./train_data.
# A trial: TERRAIN_CHOICE=300 SPATIAL_CHOICE=300 DATA=/somewhere DEST=/somewhere/models \
#   scripts/train_bundled.sh
set -euo pipefail
V=.venv/bin/ventura-viz
DATA=${DATA:-train_data}
STEPS=${STEPS:-8000}
ROUNDS=${ROUNDS:-1}
GUIDANCE=${GUIDANCE:-5}   # the classifier-free guidance the planner is validated and served with
# Terrain choice scenes (`sample --goal-choices 2` on terrain_preference: one scene, "stay on the
# sidewalk" and "drive over the grass") in the first stages and in the closed-loop round, half as
# many there. 0 (the default) is the recipe of the bundled models; a trial recipe sets e.g. 300.
TERRAIN_CHOICE=${TERRAIN_CHOICE:-0}
# Spatial choice scenes likewise ("pass the X on the left" / "on the right", one scene).
SPATIAL_CHOICE=${SPATIAL_CHOICE:-0}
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
CHOICE_SCENES=()
if [ "$TERRAIN_CHOICE" -gt 0 ]; then
    [ -f "$DATA/tchoice/episodes.json" ] || $V sample --out "$DATA/tchoice" \
        --episodes "$TERRAIN_CHOICE" --seed 81 --width 160 --height 120 --jobs 2 \
        --tasks terrain_preference --goal-choices 2 --max-duration 1.4
    CHOICE_SCENES=("$DATA/tchoice")
fi
if [ "$SPATIAL_CHOICE" -gt 0 ]; then
    [ -f "$DATA/schoice/episodes.json" ] || $V sample --out "$DATA/schoice" \
        --episodes "$SPATIAL_CHOICE" --seed 85 --width 160 --height 120 --jobs 2 \
        --tasks spatial --goal-choices 2 --max-duration 1.4
    CHOICE_SCENES+=("$DATA/schoice")
fi
# 2. Labels: the ground-truth masks, seed captions and paraphrases are what training uses; the
#    geometric tracker is the fastest way through the auto-labeller.
$V autolabel "$DATA/choice2" "$DATA/choice3" "$DATA/mixed_eps" "${CHOICE_SCENES[@]}" \
    --workspace "$DATA/ws" --tracker geometric --jobs 2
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
# 5. A closed-loop round (issue 18). Closed loop showed two things the open-loop figures hid.
#    (a) The grounding policy hardly read the plan: fed the ground-truth mask it reached 0 of 8
#        seen object goals. It is now trained on label masks (blurred, eroded, dilated, dimmed,
#        mirrored), with a plan encoder and offsets from straight ahead, on fresh episodes of
#        every task: the ground-truth mask through it reaches every goal of the development set.
#    (b) The planner, trained mostly on contrastive object-goal frames, heads for objects
#        whatever it is told; it gets one more round on the fresh episodes of every task plus
#        a small contrastive set, so that it keeps telling objects apart.
[ -f "$DATA/round2_eps/episodes.json" ] || $V sample --out "$DATA/round2_eps" --episodes 70 \
    --seed 61 --width 160 --height 120 --jobs 2
[ -f "$DATA/round2_choice/episodes.json" ] || $V sample --out "$DATA/round2_choice" \
    --episodes 120 --seed 71 --width 160 --height 120 --jobs 2 --tasks object_goal \
    --goal-choices 2 --max-duration 1.4
$V autolabel "$DATA/round2_eps" --workspace "$DATA/ws_round2" --tracker geometric --jobs 2
[ -d "$DATA/export_grounding" ] || $V export --workspace "$DATA/ws_round2" \
    --out "$DATA/export_grounding" --mask-source ground_truth --status unreviewed accepted \
    --stride 2 --split 0.85 0.15 0
CHOICE_SCENES2=()
if [ "$TERRAIN_CHOICE" -gt 0 ]; then
    [ -f "$DATA/round2_tchoice/episodes.json" ] || $V sample --out "$DATA/round2_tchoice" \
        --episodes $((TERRAIN_CHOICE / 2)) --seed 87 --width 160 --height 120 --jobs 2 \
        --tasks terrain_preference --goal-choices 2 --max-duration 1.4
    CHOICE_SCENES2=("$DATA/round2_tchoice")
fi
if [ "$SPATIAL_CHOICE" -gt 0 ]; then
    [ -f "$DATA/round2_schoice/episodes.json" ] || $V sample --out "$DATA/round2_schoice" \
        --episodes $((SPATIAL_CHOICE / 2)) --seed 89 --width 160 --height 120 --jobs 2 \
        --tasks spatial --goal-choices 2 --max-duration 1.4
    CHOICE_SCENES2+=("$DATA/round2_schoice")
fi
$V autolabel "$DATA/round2_choice" "${CHOICE_SCENES2[@]}" --workspace "$DATA/ws_round2" \
    --tracker geometric --jobs 2
[ -d "$DATA/export_round2" ] || $V export --workspace "$DATA/ws_round2" \
    --out "$DATA/export_round2" --mask-source ground_truth --status unreviewed accepted \
    --stride 2 --split 0.9 0.1 0
[ -f "$DATA/grounding/grounding_config.json" ] || $V train grounding \
    --data "$DATA/export_grounding" --out "$DATA/grounding" --plans labels --steps 4000 \
    --max-samples 6000
# The planner's closed-loop round: 1 500 steps from round 1 at lr 3e-4, a quarter of each batch
# from contrast groups. (The shipped one started from the packed round-1 model, i.e. its fp16
# weights; from "$PREV" in fp32 it may differ in the last digits.)
[ -f "$DATA/planner_r2/planner_config.json" ] || $V train planner --data "$DATA/export_round2" \
    --out "$DATA/planner_r2" --init-from "$PREV" --steps 1500 --lr 3e-4 --batch-size 8 \
    --contrast-weight 5 --contrast-fraction 0.25 --val-every 1500 --seed 2
PLANNER="$DATA/planner_r2"
# 6. Half precision into ventura_viz/models/ (or into $DEST: a trial recipe is packed beside the
#    bundle, to be evaluated before it replaces anything).
DEST=${DEST:-ventura_viz/models}
.venv/bin/ventura-viz pack-models "$PLANNER" "$DATA/grounding" --guidance "$GUIDANCE" \
    --dest "$DEST"
