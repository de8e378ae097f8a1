"""Traversability masks: the segmenter interface, PNG-folder and placeholder masks (``base``), the
OneFormer / SegFormer backends (``hf``), every backend by spec (``segmenters``), the distilled floor
segmenter (``floor_segmenter``) and its training (``distillation``, ``safernav-distill-segmenter``)."""
