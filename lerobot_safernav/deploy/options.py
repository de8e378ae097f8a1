"""Values of the deployment loop's options that the command lines list as choices, kept free of torch
so that ``safernav-replay --help`` parses without it (``encoder_cache`` checks them)."""

ENCODER_BACKENDS = ("eager", "channels_last", "onnxruntime")
"""What runs the policy's network calls (``NavigatorConfig.encoder_backend``; ``encoder_cache``)."""
