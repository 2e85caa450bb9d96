#!/usr/bin/env bash
# A choice round on top of a trained planner (issue 18): terrain and spatial instructions were
# the weakest tasks in closed loop (terrain 0.00, spatial 0.25 on the report set), and the
# bundled recipe's first stages hold few scenes where only the instruction tells the two paths
# apart. This round fine-tunes the planner on such scenes: terrain choice ("stay on the
# sidewalk" / "drive over the grass", one scene), spatial choice ("pass the X on the left" /
# "on the right"), a few object-goal choice scenes so that it keeps telling objects apart, and
# whole episodes of obstacle avoidance, object goals and free driving so that it keeps what it
# has. About 55 minutes on 2 CPU cores. Run from the repository root after `make setup`:
#   DATA=/somewhere DEST=/somewhere/models scripts/train_choice_round.sh
# INIT (default: the bundled planner) is the planner to start from; GROUNDING (default: the
# bundled policy) is packed beside the new planner unchanged.
set -euo pipefail
V=.venv/bin/ventura-viz
DATA=${DATA:-train_data_choice}
INIT=${INIT:-ventura_viz/models/tiny_planner}
GROUNDING=${GROUNDING:-ventura_viz/models/tiny_grounding}
STEPS=${STEPS:-3000}
SCENES=${SCENES:-150}
GUIDANCE=${GUIDANCE:-5}
DEST=${DEST:-$DATA/models}
mkdir -p "$DATA"
# Seeds 91-97: apart from the bundled recipe's (23-89) and from the evaluation scenes (1 000 000+).
[ -f "$DATA/tchoice/episodes.json" ] || $V sample --out "$DATA/tchoice" --episodes "$SCENES" \
    --seed 91 --width 160 --height 120 --jobs 2 --tasks terrain_preference --goal-choices 2 \
    --max-duration 1.4
[ -f "$DATA/schoice/episodes.json" ] || $V sample --out "$DATA/schoice" --episodes "$SCENES" \
    --seed 93 --width 160 --height 120 --jobs 2 --tasks spatial --goal-choices 2 \
    --max-duration 1.4
[ -f "$DATA/ochoice/episodes.json" ] || $V sample --out "$DATA/ochoice" \
    --episodes $((SCENES / 2)) --seed 95 --width 160 --height 120 --jobs 2 --tasks object_goal \
    --goal-choices 2 --max-duration 1.4
[ -f "$DATA/mixed/episodes.json" ] || $V sample --out "$DATA/mixed" --episodes 40 --seed 97 \
    --width 160 --height 120 --jobs 2 --tasks obstacle_avoidance object_goal \
    obstacle_avoidance task_agnostic
$V autolabel "$DATA/tchoice" "$DATA/schoice" "$DATA/ochoice" "$DATA/mixed" \
    --workspace "$DATA/ws" --tracker geometric --jobs 2
[ -d "$DATA/export" ] || $V export --workspace "$DATA/ws" --out "$DATA/export" \
    --mask-source ground_truth --status unreviewed accepted --stride 2 --split 0.9 0.1 0
# Half of each batch from contrast groups (the choice scenes), a gentle rate: a round that
# should add to the planner, not replace it.
[ -f "$DATA/planner/planner_config.json" ] || $V train planner --data "$DATA/export" \
    --out "$DATA/planner" --init-from "$INIT" --steps "$STEPS" --lr 3e-4 --batch-size 8 \
    --contrast-weight 5 --contrast-fraction 0.5 --val-every "$STEPS" --seed 3
$V pack-models "$DATA/planner" "$GROUNDING" --guidance "$GUIDANCE" --dest "$DEST"
