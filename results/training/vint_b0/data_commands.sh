set -e
export PYTHONPATH=/work/wt-train HF_HUB_OFFLINE=1
B=/work/main/.venv/bin
$B/safernav-sim generate --root /work/train_work/free240 --repo-id local/free240 --episodes 240 --no-obstacles --seed 1000 --frame-stride 4 --phases 1 --height 64 --width 85 --min-length 8 --max-length 25
$B/safernav-sim generate --root /work/train_work/heldout --repo-id local/heldout --episodes 24 --no-obstacles --seed 5000 --frame-stride 4 --phases 1 --height 64 --width 85 --min-length 8 --max-length 25
echo GEN_DONE
