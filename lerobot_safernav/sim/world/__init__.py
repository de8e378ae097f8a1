"""The simulated world: geometry and boxes (``scene``, ``geometry``), randomized looks (``appearance``),
corridors and the paper's layouts (``corridor``, ``layouts``, ``dynamic``), cameras and robots
(``camera``), the raycaster (``render``), kinematics and collisions (``robot``), the planner
(``planning``) and the expert (``expert``)."""
