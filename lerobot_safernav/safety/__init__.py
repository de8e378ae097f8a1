"""SAFER-Nav's safety maths: obstacle analysis and the safe target (``safe_target``), the blend
weight and blending (``blending``)."""
