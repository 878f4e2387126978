"""Embedded CPU grounding backend (``lite``): real vision on pixels, no download.

Pipeline of one ``detect`` call (:class:`backend.LiteBackend`):

1. :mod:`proposals`: class-agnostic boxes from colour seeds (vivid hue regions) and local-contrast
   regions at half resolution, sky regions removed above the estimated horizon.
2. :mod:`model`: a small CNN classifies each square context crop (32x32) into a scene category or
   background and a colour class, predicts the box's IoU with the object it covers and regresses
   the object's box; refined boxes of object-like crops are scored by a second pass.
3. :mod:`concept`: each prompt phrase is parsed (``grounding_service.parse``) to category/parent
   and colour; p(match) = p(category) x p(colour) ranks phrases per box.

Training data (:mod:`dataset`, :mod:`train`, ``sgnav models train-lite``) comes from simulator
renders; only training imports the simulator.
"""
