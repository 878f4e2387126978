"""Embedded CPU grounding backend (``lite``): real vision on pixels, no download.

Pipeline of one ``detect`` call (:class:`backend.LiteBackend`):

1. :mod:`detector`: a small single-stage, anchor-free instance detector (CenterNet-style centre
   heatmap, offset and size heads on a light backbone) on the frame shrunk to half size: one box per
   object centre, class-agnostic, so two overlapping objects of one colour are two instances.
2. :mod:`model`: a small CNN classifies each instance's square context crop (24x24, full
   resolution) into a scene category or background and a colour class, predicts the box's IoU with
   the object it covers and regresses the object's box; refined boxes are scored by a second pass.
3. :mod:`concept`: each prompt phrase is parsed (``grounding_service.parse``) to category/parent
   and colour; p(match) = p(category) x p(colour) ranks phrases per box.

``embed_text`` is the sentence encoder (``grounding_service.text_encoder``). Training data
(``training.lite``, ``sgnav models train-lite``) comes from domain-randomised simulator renders of
the training split only; only training imports the simulator.
"""
