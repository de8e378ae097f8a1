"""Network parts the policies share: EfficientNet-B0 (``efficientnet``), the image encoders behind one
interface (``image_encoders``) and ViNT's RGB-goal branch (``vint_backbone``)."""
