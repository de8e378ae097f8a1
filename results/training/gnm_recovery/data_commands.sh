# The gnm_recovery run: gnm_conv4's recipe on turns400 plus 400 recovery episodes on the same corridors
# (the one lever changed). The same 400 expert runs as turns400 (seed 3000), then recovery run r on the
# corridor of run r: start on the route (70 %: 0.3-2.5 m before a turn), veer 0.25-0.8 rad towards the
# turn's inner wall (else anywhere, either way) within the first 5 frames, the expert drives 30 frames on.
set -e
export HF_HUB_OFFLINE=1
B=.venv/bin
$B/safernav-sim generate --root work/turns400r --repo-id local/turns400r --episodes 400 --no-obstacles --seed 3000 --frame-stride 4 --phases 1 --height 64 --width 85 --min-length 8 --max-length 25 --max-turns 4 --recovery-runs 400
# held out (as in ../vint_mnv3/data_commands.sh)
$B/safernav-sim generate --root work/tecy --repo-id local/tecy --episodes 20 --no-obstacles --seed 7000 --frame-stride 4 --phases 1 --height 64 --width 85 --layouts te,cy
$B/safernav-sim generate --root work/heldout --repo-id local/heldout --episodes 24 --no-obstacles --seed 5000 --frame-stride 4 --phases 1 --height 64 --width 85 --min-length 8 --max-length 25
# training, stopped at the 90-minute budget
$B/lerobot-train --config_path=results/training/gnm_recovery/train_config.yaml
# G1 at chosen checkpoints, 10 trials per env (20 episodes)
PYTHONPATH=. $B/python results/training/gnm_recovery/g1_checkpoints.py work/gnm_recovery work/gnm_recovery_g1 10 5500 2500 3500 4000 3000 2000 1500
# the open-loop curve at four checkpoints (symlinked into one folder, as the session ran it)
mkdir -p work/curve_run/checkpoints && for s in 001000 002500 004000 005500; do ln -sfn "$PWD/work/gnm_recovery/checkpoints/$s" work/curve_run/checkpoints/$s; done
$B/python scripts/learning_curve.py work/curve_run --heldout work/heldout --tecy work/tecy --windows 160 --out results/training/gnm_recovery
