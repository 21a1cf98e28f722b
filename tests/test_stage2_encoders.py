"""Image encoders behind one interface: the built-in CNN and a frozen DINOv2 loaded from a
local transformers folder (a tiny random config here), both driving the full model."""

import pytest
import torch

from freecad_img2cad import program
from img2cad.stage2.encoders import ConvEncoder, DinoEncoder, make_encoder
from img2cad.stage2.model import ModelConfig, TrAssembler

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dino_folder(tmp_path_factory):
    from transformers import Dinov2Config, Dinov2Model

    folder = tmp_path_factory.mktemp("dinov2-tiny")
    cfg = Dinov2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
                       image_size=224, patch_size=14)
    torch.manual_seed(0)
    Dinov2Model(cfg).save_pretrained(str(folder))
    return str(folder)


def test_the_cnn_gives_an_8x8_token_grid():
    tokens = ConvEncoder(24)(torch.rand(2, 3, 128, 128))
    assert tokens.shape == (2, 64, 24)


def test_dinov2_loads_from_a_local_folder_frozen_and_projects_patch_tokens(dino_folder):
    enc = make_encoder("dinov2", 24, dino_folder)
    assert isinstance(enc, DinoEncoder) and enc.size == 224
    assert not any(p.requires_grad for p in enc.backbone.parameters())
    enc.train()
    assert not enc.backbone.training  # frozen means no dropout either
    images = torch.rand(2, 3, 224, 224)
    tokens = enc(images)
    assert tokens.shape == (2, 16 * 16, 24)  # 256 patch tokens, no CLS
    tokens.sum().backward()
    assert enc.project.weight.grad is not None


def test_a_model_with_dinov2_ships_without_the_backbone(dino_folder):
    cfg = ModelConfig("table", width=24, heads=2, row_depth=1, global_depth=1, ffn=24, components=2,
                      image_encoder="dinov2", image_folder=dino_folder, vocabulary=program.VOCABULARY["table"])
    model = TrAssembler(cfg)
    shipped = model.weights()
    assert "image.project.weight" in shipped and not any(k.startswith("image.backbone.") for k in shipped)
    again = TrAssembler(cfg)
    again.load_weights(shipped)
    assert torch.equal(again.image.project.weight, model.image.project.weight)


def test_unknown_or_incomplete_encoder_settings_are_refused(tmp_path):
    with pytest.raises(ValueError, match="needs a local folder"):
        make_encoder("dinov2", 16)
    with pytest.raises(ValueError, match="unknown image encoder"):
        make_encoder("clip", 16)
    with pytest.raises(OSError):
        make_encoder("dinov2", 16, str(tmp_path / "empty"))
