# Embedded demo, stage 1: ViNT trained from scratch on obstacle-free simulated corridors (the paper's
# protocol starts SAFER-Nav from a ViNT trained without the safety data). Small enough for 2 CPU cores.
dataset:
  repo_id: local/safernav_demo_free
  root: outputs/demo/data_free       # written by `safernav-sim generate --root outputs/demo/data_free --no-obstacles ...` (scripts/demo.sh)
policy:
  type: vint
  device: cpu
  metric_waypoint_spacing: 0.05      # the simulator's expert drives 0.2 m/s at 4 Hz: 0.05 m per step
  scheduler_warmup_steps: 15         # ViNT warms up 4 of 100 epochs; ~10 % here
  push_to_hub: false
steps: 150
batch_size: 4
num_workers: 0                       # worker start-up costs more than it saves on 2 cores
log_freq: 25
save_freq: 150
seed: 1000
output_dir: outputs/demo/vint
