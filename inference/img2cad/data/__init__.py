"""Procedural CAD-ified furniture: ground-truth programs, meshes, labelled point
clouds and photo-like renders, written as a dataset with splits and statistics.

`sample.generate(category, seed)` is the whole generation step as a plain
function, so any process pool or cluster engine can spread it out.
"""
