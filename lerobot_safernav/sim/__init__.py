"""A small headless corridor simulator for SAFER-Nav (numpy only).

* :mod:`.world`: the simulated world: boxes and corridor layouts (``scene``, ``appearance``,
  ``corridor``, ``layouts``, ``dynamic``, ``geometry``), cameras and the paper's robots (``camera``),
  the raycaster (``render``), differential-drive kinematics and collisions (``robot``), A* (``planning``)
  and the pure-pursuit expert (``expert``);
* :mod:`.env`: a corridor trial as a task and a gym env (``--env.type=safernav_corridor``, whose config
  is :mod:`lerobot_safernav.envs.configs`); :mod:`.datagen`: expert episodes written as a SAFER-Nav
  LeRobotDataset; :mod:`.preview` (matplotlib);
* :mod:`.evaluation`: the closed loop (``adapters``, ``care``, ``runner``), the benchmark
  (``methods``, ``benchmark``, ``benchmark_report``, ``stats``) and the study (``study``, ``study_report``);
* :mod:`.cli` (``safernav-sim``).

Package ``__init__`` files import nothing: import each module by its path.
"""
