"""Stage 1: image -> discrete structure (category, symmetry, parts, command types).

predictor.py is the interface (load_predictor, StructurePredictor, StructurePrediction);
the built-in model is model.py + tokens.py (grammar-constrained decoding), trained by
train.py; vlm.py and ollama.py are the large-model backends, repaired by repair.py.
"""
