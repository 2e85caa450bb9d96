#!/usr/bin/env bash
# A choice round on top of a trained planner (issue 18): scenes where only the instruction
# tells two paths apart, plus whole episodes so that the planner keeps what it has. Sets, each
# N scenes rendered twice (0 leaves a set out):
#   TERRAIN=N  "stay on the sidewalk" / "drive over the grass", one scene (seed 91)
#   SPATIAL=N  "pass the X on the left" / "on the right" (seed 93)
#   VERB=N     "avoid the X" / "go to the X", the object 3-5 m ahead (seed 99): probed 2.5 m
#              from an obstacle, the planner drew its straight path through it whatever the verb
#   OBJECT=N   object-goal choice scenes, two objects (seed 95), so it keeps telling them apart
#   VERB_DRIVEN=N  verb choice scenes driven to the goal at 5 Hz (seed 101): the states during
#              and after the swerve, not only the start
# and 40 whole episodes of obstacle avoidance, object goals and free driving (seed 97). Seeds
# 91-99 are apart from the bundled recipe's (23-89) and from the evaluation scenes (1 000 000+).
# Run from the repository root after `make setup`:
#   DATA=/somewhere DEST=/somewhere/models VERB=200 scripts/train_choice_round.sh
# INIT (default: the bundled planner) is the planner to start from; GROUNDING (default: the
# bundled policy) is packed beside the new planner unchanged. On 2 CPU cores: about 2.5 min
# per 100 scenes of sampling, 3.5 min per 1 000 steps.
set -euo pipefail
V=.venv/bin/ventura-viz
DATA=${DATA:-train_data_choice}
INIT=${INIT:-ventura_viz/models/tiny_planner}
GROUNDING=${GROUNDING:-ventura_viz/models/tiny_grounding}
STEPS=${STEPS:-2000}
TERRAIN=${TERRAIN:-0}
SPATIAL=${SPATIAL:-150}
VERB=${VERB:-200}
OBJECT=${OBJECT:-75}
VERB_DRIVEN=${VERB_DRIVEN:-60}
GUIDANCE=${GUIDANCE:-5}
DEST=${DEST:-$DATA/models}
mkdir -p "$DATA"
SETS=()
choice_set() {   # name, scenes, seed, task type
    [ "$2" -gt 0 ] || return 0
    [ -f "$DATA/$1/episodes.json" ] || $V sample --out "$DATA/$1" --episodes "$2" --seed "$3" \
        --width 160 --height 120 --jobs 2 --tasks "$4" --goal-choices 2 --max-duration 1.4
    SETS+=("$DATA/$1")
}
choice_set tchoice "$TERRAIN" 91 terrain_preference
choice_set schoice "$SPATIAL" 93 spatial
choice_set vchoice "$VERB" 99 obstacle_avoidance
choice_set ochoice "$OBJECT" 95 object_goal
if [ "$VERB_DRIVEN" -gt 0 ]; then
    [ -f "$DATA/vdriven/episodes.json" ] || $V sample --out "$DATA/vdriven" \
        --episodes "$VERB_DRIVEN" --seed 101 --width 160 --height 120 --rate 5 --jobs 2 \
        --tasks obstacle_avoidance --goal-choices 2
    SETS+=("$DATA/vdriven")
fi
[ -f "$DATA/mixed/episodes.json" ] || $V sample --out "$DATA/mixed" --episodes 40 --seed 97 \
    --width 160 --height 120 --jobs 2 --tasks obstacle_avoidance object_goal \
    obstacle_avoidance task_agnostic
$V autolabel "${SETS[@]}" "$DATA/mixed" \
    --workspace "$DATA/ws" --tracker geometric --jobs 2
[ -d "$DATA/export" ] || $V export --workspace "$DATA/ws" --out "$DATA/export" \
    --mask-source ground_truth --status unreviewed accepted --stride 2 --split 0.9 0.1 0
# Half of each batch from contrast groups (the choice scenes), a gentle rate: a round that
# should add to the planner, not replace it.
[ -f "$DATA/planner/planner_config.json" ] || $V train planner --data "$DATA/export" \
    --out "$DATA/planner" --init-from "$INIT" --steps "$STEPS" --lr 3e-4 --batch-size 8 \
    --contrast-weight 5 --contrast-fraction 0.5 --val-every "$STEPS" --seed 3
$V pack-models "$DATA/planner" "$GROUNDING" --guidance "$GUIDANCE" --dest "$DEST"
