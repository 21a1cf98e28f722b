"""transformers VLM backends: Qwen2-VL and Mllama (Llama-3.2-Vision) from a local folder,
with an optional LoRA adapter (peft), and the fine-tune that builds such an adapter from
our generated data with the loss on the answer tokens only.

Inputs are built here rather than by a model's processor class: the prompt is written in
the model family's chat format with the image placeholder expanded as the model expects
(Qwen2-VL: one <|image_pad|> per merged patch, plus mm_token_type_ids; Mllama: one
<|image|> token and a cross-attention mask over its tiles). The folder needs the model
(config.json, weights) and a tokenizer; the image preprocessor's settings are read from
preprocessor_config.json when present. Nothing is downloaded (local_files_only).
4-bit NF4 loading is used only on a GPU.
"""

import json
import os

from ..images import as_image
from . import prompt, repair
from .predictor import StructurePrediction, StructurePredictor, check_request

FAMILIES = ("qwen2_vl", "mllama")


class VLMError(RuntimeError):
    """A VLM folder or adapter cannot be used: the message names the path and the cause."""


def family_of(folder):
    path = os.path.join(folder, "config.json")
    try:
        with open(path, encoding="utf-8") as f:
            kind = json.load(f).get("model_type")
    except OSError as e:
        raise VLMError("%s: cannot read the model config (%s)" % (path, e.strerror or e)) from None
    except ValueError as e:
        raise VLMError("%s: not valid JSON (%s)" % (path, e)) from None
    if kind not in FAMILIES:
        raise VLMError("%s: model_type %r is not supported (expected one of: %s)" % (path, kind, ", ".join(FAMILIES)))
    return kind


class Format:
    """How one model family turns (question, image[, answer]) into model inputs."""

    def __init__(self, family, folder, tokenizer, config):
        from transformers import MllamaImageProcessor, Qwen2VLImageProcessor

        self.family, self.tokenizer, self.config = family, tokenizer, config
        cls = Qwen2VLImageProcessor if family == "qwen2_vl" else MllamaImageProcessor
        has_settings = os.path.isfile(os.path.join(folder, "preprocessor_config.json"))
        self.images = cls.from_pretrained(folder, local_files_only=True) if has_settings else cls()

    def _ids(self, text):
        return self.tokenizer(text, add_special_tokens=False)["input_ids"]

    def inputs(self, question, image, answer=None):
        """dict of batch-1 tensors; with an answer also `labels` (-100 outside the answer)."""
        import torch

        image = as_image(image)
        if self.family == "qwen2_vl":
            pixels = self.images(images=[image], return_tensors="pt")
            grid = pixels["image_grid_thw"]
            merge = self.config.vision_config.spatial_merge_size
            count = int(grid.prod()) // (merge * merge)
            prefix = (self._ids("<|im_start|>user\n") + [self.config.vision_start_token_id]
                      + [self.config.image_token_id] * count + [self.config.vision_end_token_id]
                      + self._ids(question + "<|im_end|>\n<|im_start|>assistant\n"))
            extra = {"pixel_values": pixels["pixel_values"], "image_grid_thw": grid}
        else:
            pixels = self.images(images=[[image]], return_tensors="pt")
            prefix = (self._ids("<|begin_of_text|><|start_header_id|>user<|end_header_id|>\n\n")
                      + [self.config.image_token_index]
                      + self._ids(question + "<|eot_id|><|start_header_id|>assistant<|end_header_id|>\n\n"))
            extra = {k: pixels[k] for k in ("pixel_values", "aspect_ratio_ids", "aspect_ratio_mask")}
        ids = list(prefix)
        if answer is not None:
            ids += self._ids(answer) + [self.tokenizer.eos_token_id]
        input_ids = torch.tensor([ids])
        out = {"input_ids": input_ids, "attention_mask": torch.ones_like(input_ids), **extra}
        if self.family == "qwen2_vl":
            out["mm_token_type_ids"] = (input_ids == self.config.image_token_id).int()
        else:
            tiles = int(pixels["num_tiles"][0][0])
            mask = torch.zeros(1, len(ids), 1, pixels["pixel_values"].shape[2], dtype=torch.long)
            mask[0, prefix.index(self.config.image_token_index):, 0, :tiles] = 1
            out["cross_attention_mask"] = mask
        if answer is not None:
            labels = input_ids.clone()
            labels[0, :len(prefix)] = -100  # loss on the answer only (the official code also trains on the prompt)
            out["labels"] = labels
        return out


def load(folder, adapter=None, four_bit=None, trainable=False):
    """(model, tokenizer, Format) from a local folder; `adapter` a LoRA folder from `finetune`."""
    import torch
    from transformers import AutoTokenizer, MllamaForConditionalGeneration, Qwen2VLForConditionalGeneration

    family = family_of(folder)
    cls = Qwen2VLForConditionalGeneration if family == "qwen2_vl" else MllamaForConditionalGeneration
    options = {"local_files_only": True}
    gpu = torch.cuda.is_available()
    if four_bit is None:
        four_bit = gpu
    if four_bit:
        if not gpu:
            raise VLMError("%s: 4-bit loading needs a CUDA GPU; none is available" % folder)
        try:
            from transformers import BitsAndBytesConfig

            options["quantization_config"] = BitsAndBytesConfig(
                load_in_4bit=True, bnb_4bit_quant_type="nf4", bnb_4bit_use_double_quant=True,
                bnb_4bit_compute_dtype=torch.bfloat16)
        except ImportError as e:
            raise VLMError("4-bit loading needs bitsandbytes (%s)" % e) from None
    try:
        tokenizer = AutoTokenizer.from_pretrained(folder, local_files_only=True)
        model = cls.from_pretrained(folder, **options)
    except (OSError, ValueError) as e:
        raise VLMError("%s: cannot load the %s model or its tokenizer (%s)" % (folder, family, e)) from None
    if gpu and not four_bit:
        model = model.to("cuda")
    if adapter is not None:
        from peft import PeftModel

        if not os.path.isfile(os.path.join(adapter, "adapter_config.json")):
            raise VLMError("%s: no adapter_config.json (not a LoRA adapter folder)" % adapter)
        model = PeftModel.from_pretrained(model, adapter, is_trainable=trainable)
    return model, tokenizer, Format(family, folder, tokenizer, model.config)


class VLMPredictor(StructurePredictor):
    def __init__(self, path, adapter=None, max_new_tokens=1024, four_bit=None, fallback=None, mapper=None):
        if path is None:
            raise VLMError("the vlm backend needs the path of a local model folder")
        self.model, self.tokenizer, self.format = load(path, adapter, four_bit)
        self.model.eval()
        self.max_new_tokens, self.fallback, self.mapper = max_new_tokens, fallback, mapper
        self.source = "vlm:" + os.path.basename(os.path.normpath(path))

    def generate(self, question, image, n):
        """n answers (beam search when n > 1) with their mean token log-probabilities."""
        import torch

        inputs = {k: v.to(self.model.device) for k, v in self.format.inputs(question, image).items()}
        with torch.no_grad():
            out = self.model.generate(**inputs, max_new_tokens=self.max_new_tokens, do_sample=False, num_beams=n,
                                      num_return_sequences=n, output_scores=True, return_dict_in_generate=True,
                                      pad_token_id=self.tokenizer.eos_token_id)
        start = inputs["input_ids"].shape[1]
        texts = self.tokenizer.batch_decode(out.sequences[:, start:], skip_special_tokens=True)
        if n > 1:
            scores = out.sequences_scores.tolist()
        else:
            steps = self.model.compute_transition_scores(out.sequences, out.scores, normalize_logits=True)
            scores = [float(steps[0].mean())]
        return list(zip(texts, scores))

    def predict(self, image, category="auto", n=1):
        wanted = check_request(category, n)
        question = prompt.question(wanted)
        fallback = None
        if self.fallback is not None:
            def fallback(img, cat):
                return self.fallback.predict(img, cat or "auto")[0].structure
        def retry(reason):
            return self.generate(prompt.retry_question(question, reason), image, 1)[0][0]

        out, seen = [], set()
        for text, score in self.generate(question, image, n):
            found, notes, used = repair.resolve(text, wanted, image, retry, fallback, self.mapper)
            if found not in seen:
                seen.add(found)
                out.append(StructurePrediction(found, score, "builtin" if used else self.source, notes))
        return out


def finetune(folder, records, out, steps=100, lr=2e-4, seed=0, views=None, log=print):
    """Train a LoRA adapter (r 16, alpha 16, dropout 0.05, q_proj/v_proj) on records' views with
    the loss on the answer tokens only; writes the adapter into `out`. Returns the last loss."""
    import random

    import torch
    from peft import LoraConfig, get_peft_model

    model, _, fmt = load(folder)
    torch.manual_seed(seed)
    model = get_peft_model(model, LoraConfig(r=16, lora_alpha=16, lora_dropout=0.05,
                                             target_modules=["q_proj", "v_proj"]))
    model.train()
    examples = [(rec, k) for rec in records for k in range(len(rec.images) if views is None else min(views, len(rec.images)))]
    if not examples:
        raise VLMError("no training examples (records without images)")
    params = [p for p in model.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=lr)
    rng = random.Random(seed)
    loss = None
    for step in range(steps):
        rec, k = rng.choice(examples)
        inputs = {key: v.to(model.device) for key, v in fmt.inputs(prompt.question(rec.category), rec.image(k),
                                                                      rec.structure()).items()}
        loss = model(**inputs).loss
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, 0.3)
        optimizer.step()
        if (step + 1) % 10 == 0 or step + 1 == steps:
            log("step %d/%d  loss %.4f" % (step + 1, steps, loss.item()))
    model.save_pretrained(out)
    return loss.item()
