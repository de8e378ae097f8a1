"""Closed-loop evaluation in the simulator: policies and scripted drivers as adapters (``adapters``,
``care``), episodes (``runner``), the benchmark's methods, runs, tables and statistics (``methods``,
``benchmark``, ``benchmark_report``, ``stats``) and the study (``study``, ``study_report``)."""
