# Embedded demo, stage 2: SAFER-Nav fine-tuned on simulated corridors with boxes, starting from the
# stage-1 ViNT (backbone frozen, segmentation encoder copied from its observation encoder; paper §4.5).
# Sized for a few minutes on 2 CPU cores; the paper's values are in huron_finetune.yaml beside it.
dataset:
  repo_id: local/safernav_demo
  root: outputs/demo/data            # written by `safernav-sim generate --root outputs/demo/data ...` (scripts/demo.sh)
policy:
  type: safernav
  device: cpu
  vint_checkpoint: outputs/demo/vint/checkpoints/last/pretrained_model
  metric_waypoint_spacing: 0.05      # the simulator's expert drives 0.2 m/s at 4 Hz: 0.05 m per step
  scheduler_warmup_steps: 15         # ~10 % of the steps, like the paper's 3 of 30 epochs
  push_to_hub: false
steps: 150
batch_size: 4
num_workers: 0
log_freq: 25
save_freq: 150
seed: 1000
output_dir: outputs/demo/safernav
