"""The transformers VLM backends end to end with tiny random Qwen2-VL and Mllama models
saved to a local folder (no download): prediction with repair, answer-only fine-tuning,
LoRA adapters."""
import json
import os

import numpy as np
import pytest
import torch
from tokenizers import Tokenizer, decoders, models, pre_tokenizers, trainers
from transformers import (MllamaConfig, MllamaForConditionalGeneration, PreTrainedTokenizerFast, Qwen2VLConfig,
                          Qwen2VLForConditionalGeneration)

from freecad_img2cad import structure
from cli_runner import generate_dataset, run_cli
from img2cad.data import dataset
from img2cad.stage1 import predictor, prompt, vlm

SPECIAL = {"qwen2_vl": ["<|endoftext|>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>",
                        "<|image_pad|>"],
           "mllama": ["<|end_of_text|>", "<|begin_of_text|>", "<|start_header_id|>", "<|end_header_id|>",
                      "<|eot_id|>", "<|image|>"]}
ANSWER = "@category table\n\n# top 0\n<SOL>\nL\nL\nL\nL\nE\n"


def tiny_tokenizer(folder, special):
    """A byte-level BPE tokenizer trained on the prompt and some structure text."""
    tok = Tokenizer(models.BPE())
    tok.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False)
    tok.decoder = decoders.ByteLevel()
    corpus = [prompt.question(None), prompt.question("table"), ANSWER, "<CUT>\nA\nR\nE symmetric\n"] * 3
    tok.train_from_iterator(corpus, trainers.BpeTrainer(vocab_size=400, special_tokens=special,
                                                        initial_alphabet=pre_tokenizers.ByteLevel.alphabet()))
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, eos_token=special[0], pad_token=special[0])
    fast.save_pretrained(folder)
    return fast


def tiny_model(folder, family):
    tok = tiny_tokenizer(folder, SPECIAL[family])
    ids = {s: tok.convert_tokens_to_ids(s) for s in SPECIAL[family]}
    text = dict(vocab_size=len(tok), hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_attention_heads=2,
                num_key_value_heads=1, bos_token_id=1, eos_token_id=0, pad_token_id=0)
    if family == "qwen2_vl":
        text["rope_parameters"] = {"rope_type": "default", "mrope_section": [2, 3, 3], "rope_theta": 10000.0}
        cfg = Qwen2VLConfig(text_config=text, vision_config=dict(depth=1, embed_dim=32, hidden_size=32, num_heads=2,
                                                                 mlp_ratio=2),
                            image_token_id=ids["<|image_pad|>"], vision_start_token_id=ids["<|vision_start|>"],
                            vision_end_token_id=ids["<|vision_end|>"], video_token_id=0, eos_token_id=0)
        model, images = Qwen2VLForConditionalGeneration, {"image_processor_type": "Qwen2VLImageProcessor",
                                                          "min_pixels": 56 * 56, "max_pixels": 56 * 56}
    else:
        cfg = MllamaConfig(
            vision_config=dict(hidden_size=32, intermediate_size=64, num_hidden_layers=2, num_global_layers=1,
                               attention_heads=2, image_size=28, patch_size=14, max_num_tiles=1,
                               intermediate_layers_indices=[0], vision_output_dim=64, supported_aspect_ratios=[[1, 1]]),
            text_config=dict(text, cross_attention_layers=[1]), image_token_index=ids["<|image|>"])
        model, images = MllamaForConditionalGeneration, {"image_processor_type": "MllamaImageProcessor",
                                                         "size": {"height": 28, "width": 28}, "max_image_tiles": 1}
    torch.manual_seed(0)
    model(cfg).save_pretrained(folder)
    with open(os.path.join(folder, "preprocessor_config.json"), "w") as f:
        json.dump(images, f)


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("vlm")
    out = {}
    for family in vlm.FAMILIES:
        out[family] = str(root / family)
        tiny_model(out[family], family)
    generate_dataset(str(root / "data"), "table", 3, seed=4)
    return out, root


class Backup(predictor.StructurePredictor):
    def predict(self, image, category="auto", n=1):
        return [predictor.StructurePrediction(structure.parse(ANSWER), 0.0, "builtin")]


class Identity:
    def map(self, name, category):
        return name, None


@pytest.mark.parametrize("family", vlm.FAMILIES)
def test_random_model_answers_go_through_repair_and_fallback(folders, family):
    folder = folders[0][family]
    pred = predictor.load_predictor("vlm", folder, max_new_tokens=12, fallback=Backup(), mapper=Identity())
    image = np.zeros((60, 40, 3), np.uint8)
    [found] = pred.predict(image, "table")
    assert found.structure == structure.parse(ANSWER)  # a random model's text never parses
    assert found.source == "builtin" and any("did not parse" in n for n in found.notes)
    assert any("retry did not parse either" in n for n in found.notes)  # a re-ask came first
    answers = pred.generate("question", image, 2)
    assert len(answers) == 2 and all(isinstance(t, str) and s <= 0 for t, s in answers)


@pytest.mark.parametrize("family", vlm.FAMILIES)
def test_the_loss_covers_the_answer_only(folders, family):
    model, tok, fmt = vlm.load(folders[0][family])
    inputs = fmt.inputs(prompt.question("table"), np.zeros((50, 50, 3), np.uint8), ANSWER)
    kept = inputs["labels"][0][inputs["labels"][0] != -100].tolist()
    assert tok.decode(kept) == ANSWER + tok.eos_token
    assert inputs["labels"].shape == inputs["input_ids"].shape
    assert torch.isfinite(model(**inputs).loss)


def test_finetune_command_writes_an_adapter_that_lowers_the_loss(folders, capsys):
    (paths, root) = folders
    folder, out = paths["qwen2_vl"], str(root / "adapter")
    assert run_cli(["train", "vlm", "--model", folder, "--data", str(root / "data"), "--out", out,
                    "--steps", "30", "--lr", "2e-2"]) == 0
    adapter = json.load(open(os.path.join(out, "adapter_config.json")))
    assert sorted(adapter["target_modules"]) == ["q_proj", "v_proj"] and adapter["r"] == 16
    rec = dataset.records(str(root / "data"), "train")[0]

    def loss(adapter_dir):
        model, _, fmt = vlm.load(folder, adapter_dir)
        model.eval()
        with torch.no_grad():
            return float(model(**fmt.inputs(prompt.question(rec.category), rec.image(0), rec.structure())).loss)

    assert loss(out) < loss(None) - 0.1  # a tiny random model learns slowly through LoRA on q/v only


def test_unusable_folders_are_clear_errors(tmp_path, folders):
    with pytest.raises(vlm.VLMError, match="config.json: cannot read"):
        vlm.load(str(tmp_path))
    (tmp_path / "config.json").write_text('{"model_type": "llava"}')
    with pytest.raises(vlm.VLMError, match="model_type 'llava' is not supported"):
        vlm.load(str(tmp_path))
    if not torch.cuda.is_available():
        with pytest.raises(vlm.VLMError, match="4-bit loading needs a CUDA GPU"):
            vlm.load(folders[0]["qwen2_vl"], four_bit=True)
    with pytest.raises(vlm.VLMError, match="no adapter_config.json"):
        vlm.load(folders[0]["qwen2_vl"], adapter=str(tmp_path))
