"""Detector / verifier / text-encoder backends behind one interface (``base.GroundingBackend``)."""
