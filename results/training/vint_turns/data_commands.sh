# Data of the run (safernav-sim from this repository; 32.7 min for the 400 runs beside other jobs).
set -e
export HF_HUB_OFFLINE=1
B=.venv/bin
# training: 400 distinct random obstacle-free corridors with 0..4 turns x 1 phase (30,508 frames, 0.2 m and 1 s apart).
# It ran as this Python call, which is what the command below does (min_frames=8 never binds: a corridor of
# >= 8 m gives >= 40 frames); it was written as local/turns600 and the folder renamed.
#   generate_dataset('work/turns400', 'local/turns400', num_episodes=400, obstacles=False, seed=3000, height=64,
#       width=85, frame_stride=4, phases=1, min_frames=8, layout_kwargs={'length_range': (8.0, 25.0), 'max_turns': 4})
$B/safernav-sim generate --root work/turns400 --repo-id local/turns400 --episodes 400 --no-obstacles --seed 3000 --frame-stride 4 --phases 1 --height 64 --width 85 --min-length 8 --max-length 25 --max-turns 4
# held out: the vint_mnv3 run's heldout and tecy sets (see ../vint_mnv3/data_commands.sh)
# training (stopped after the step-800 checkpoint for the session's time: 43.1 min, 204,800 pairs)
$B/lerobot-train --config_path=results/training/vint_turns/train_config.yaml --dataset.root=work/turns400 --output_dir=work/vint_turns
# the curve (open loop at every other checkpoint, G1 at the last)
$B/python scripts/learning_curve.py work/vint_turns --heldout work/heldout --tecy work/tecy --windows 160 --g1-trials 5 --g1-last-only --out results/training/vint_turns
