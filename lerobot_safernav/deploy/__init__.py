"""Real-time deployment of the navigation policies (``safernav``, ``vint``, ``gnm``, ``nomad``; paper §4.7).

* :class:`Navigator` (``navigator.py``; its config and commands in ``commands.py``): camera frame in, (v, w) out, no ROS needed; online
  segmentation or caller-supplied masks, a context buffer at the training interval, incremental
  encoding, blending, topomap localization, ViNT's PD controller and the stop rules.
* ``preprocess.py``: camera frames -> network inputs by the training frames' path (conversion's
  crop and resize to the stored size, then the policy's processor step).
* ``encoder_cache.py``: per-frame token caches and the batched candidate evaluation (a backend of
  the policy's inference), with the naive full recompute it must equal.
* ``realtime.py``: dropped-frame and late-step accounting, and a replay at the camera's rate
  against the wall clock (``safernav-replay --realtime``).
* ``replay.py`` (drawing in ``replay_drawing.py``): a recorded image folder or LeRobotDataset episode -> annotated PNGs and a path plot.
* ``navigation.py``: topomap localization and ViNT's PD controller, pure functions (the simulator
  drives policies with them too); ``topomap.py``: ``safernav-topomap``.
* ``ros2_node.py``: a thin ``rclpy`` adapter; importing this package never imports ``rclpy``.

The package ``__init__`` imports nothing: import each module by its path
(``from lerobot_safernav.deploy.navigator import Navigator``).
"""
