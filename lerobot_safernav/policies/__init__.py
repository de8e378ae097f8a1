"""The navigation policies, one folder per type as LeRobot lays out its own (``policies/<type>/``:
``configuration_<type>``, ``modeling_<type>``, ``processor_<type>``), the base they share
(``configuration_navigation``, ``modeling_navigation``, ``processor_navigation``, ``policy_common``,
``goal_sampling``) and the registry that lists them (``registry``)."""
