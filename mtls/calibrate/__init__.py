"""Calibrating the detector from labelled trees (mtls train).

Learned models over the paper's stages, scored as the paper scores.
"""
