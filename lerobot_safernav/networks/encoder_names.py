"""The names of the image encoders (``image_encoders``), in a module without torch or torchvision, so
that configurations validate ``image_encoder`` without importing the networks."""

IMAGE_ENCODERS = ("efficientnet-b0", "mobilenet-v3-small", "mobilenet-v2", "conv4")
