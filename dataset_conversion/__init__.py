"""HuRoN/SACSoN -> SAFER-Nav LeRobotDataset v3 with traversability masks (``safernav-convert``).

Inputs (``sources``): ViNT trajectory folders (``<traj>/<i>.jpg`` + ``traj_data.pkl``, optional
``data_splits``), raw SACSoN ROS 1 bags (read with ``rosbags``, resampled as ViNT's
``process_bags.py`` does), or an existing LeRobotDataset such as ``lerobot/berkeley_gnm_sac_son``.

Pipeline: split (``splits``) -> per-item conversion (``pipeline``: the same frame rules for every
source - cut where the robot does not move forward (raw bags exactly as ViNT's ``filter_backwards``,
trajectories into their whole forward runs) unless ``--keep-backward``; an unreadable frame dropped alone, splitting its episode; every dropped frame
counted per input - then segmentation with ``lerobot_safernav.segmentation``) -> resumable staging
(``staging``, removed once the dataset is written unless ``--keep-staging``) -> LeRobotDataset
written through ``lerobot_safernav.schema`` with splits, mask source, manifest and dataset card (``writer``);
``merge`` combines shards with LeRobot's ``aggregate_datasets``. ``convert.run_conversion`` is the
Python entry point, ``cli.main`` the command line. ``synthetic`` and ``tiny_models`` build small
offline inputs and models for tests, benchmarks and demos; ``readback`` reads a dataset back.

Examples::

    safernav-convert vint /data/sacson --data-splits /data/data_splits/sacson -o /data/safernav_huron
    safernav-convert bags /data/sacson_bags -o /data/huron_bags --num-workers 4
    safernav-convert lerobot lerobot/berkeley_gnm_sac_son --root /data/sac_son -o /data/huron_hub \\
        --image-key observation.images.image --position-field 'observation.state[0:2]' --yaw-field 'observation.state[2]'
    # on machine i of n, then on one machine:
    safernav-convert vint /shared/sacson -o /scratch/shard_$i --shard $i/$n
    safernav-convert merge /scratch/shard_* -o /data/safernav_huron
"""
