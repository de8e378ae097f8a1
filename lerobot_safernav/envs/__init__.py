"""LeRobot env configs: ``--env.type=safernav_corridor`` (``configs``), light enough for the package's
``__init__`` to register; the simulator itself is imported only when an env is made."""
