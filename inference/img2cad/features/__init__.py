"""Frozen pretrained image features (EfficientNet-Lite0, ImageNet), computed once per image
and cached beside each view of a generated dataset for training, and the image side both model
stages build on them (adapter.py).
"""
