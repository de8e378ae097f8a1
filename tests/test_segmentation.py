"""Segmentation backends (lerobot_safernav.segmentation.base) on tiny offline models and PNG folders."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from tiny_segmenters import one_torch_thread, tiny_oneformer_dir, tiny_segformer_dir  # noqa: F401 (fixture)

from lerobot_safernav import schema
from lerobot_safernav.segmentation.base import (
    ADE20K_TRAVERSABLE_IDS,
    EmptyMaskSegmenter,
    ModelNotAvailableError,
    PrecomputedMaskFolder,
    SegmentationError,
    Segmenter,
    parse_class_ids,
    traversable_from_semantic,
)
from lerobot_safernav.segmentation.hf import (
    ONEFORMER_SEMANTIC_TASK_TOKEN_IDS,
    OneFormerSegmenter,
    SegFormerSegmenter,
    TaskTokenMismatchError,
    semantic_task_inputs,
)
from lerobot_safernav.segmentation.segmenters import (
    SEGMENTER_SPEC_HELP,
    make_segmenter,
    mask_source_of_provenance,
)
from lerobot_safernav.testing.tiny_models import corridor_frames


def test_traversable_from_semantic_default_floor_classes():
    semantic = np.array([[3, 13, 29, 0], [28, 6, 3, 150]])
    expected = np.array([[True, True, True, False], [False, False, True, False]])
    mask = traversable_from_semantic(semantic)
    assert ADE20K_TRAVERSABLE_IDS == (3, 13, 29)
    assert mask.dtype == bool
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_array_equal(traversable_from_semantic(semantic, (6, 28)), np.isin(semantic, [6, 28]))
    with pytest.raises(ValueError, match=r"must be \(H, W\)"):
        traversable_from_semantic(np.zeros((2, 2, 2)))


def test_parse_class_ids():
    assert parse_class_ids("29, 3,13,3") == (3, 13, 29)
    with pytest.raises(ValueError, match="'3;13' must be comma-separated integers"):
        parse_class_ids("3;13")


def test_semantic_task_inputs_are_the_clip_ids_of_the_semantic_prompt():
    ids = semantic_task_inputs(2)
    assert tuple(ids.shape) == (2, 77)
    assert ids[0, :7].tolist() == [49406, 518, 10549, 533, 29119, 1550, 49407]
    assert ids[:, 7:].abs().sum().item() == 0
    assert ONEFORMER_SEMANTIC_TASK_TOKEN_IDS[0] == 49406 and ONEFORMER_SEMANTIC_TASK_TOKEN_IDS[-1] == 49407


@pytest.fixture(scope="module")
def oneformer(tmp_path_factory):
    return OneFormerSegmenter(str(tiny_oneformer_dir(tmp_path_factory)), device="cpu", batch_size=3)


def test_oneformer_semantic_maps_and_class_rule(oneformer):
    frames = corridor_frames(5, height=48, width=64, seed=11) + corridor_frames(
        1, height=30, width=40, seed=3
    )
    maps = oneformer.semantic_maps(frames)
    assert [m.shape for m in maps] == [f.shape[:2] for f in frames]
    assert all(m.dtype == np.int64 and m.min() >= 0 and m.max() < 150 for m in maps)
    masks = oneformer.traversable_masks(frames)
    for m, mask in zip(maps, masks, strict=True):
        np.testing.assert_array_equal(mask, np.isin(m, ADE20K_TRAVERSABLE_IDS))
    # the tiny model is built so that its masks are not trivially constant
    all_pixels = np.concatenate([m.ravel() for m in masks])
    assert 0 < all_pixels.mean() < 1
    assert isinstance(oneformer, Segmenter)


def test_oneformer_is_deterministic_across_batch_sizes(oneformer, tmp_path_factory):
    frames = corridor_frames(4, seed=5)
    single = OneFormerSegmenter(str(tiny_oneformer_dir(tmp_path_factory)), device="cpu", batch_size=1)
    for a, b in zip(oneformer.semantic_maps(frames), single.semantic_maps(frames), strict=True):
        np.testing.assert_array_equal(a, b)


def test_oneformer_provenance_names_model_and_weights(oneformer, tmp_path_factory):
    prov = oneformer.provenance()
    assert prov["backend"] == "oneformer"
    assert prov["model_id"] == str(tiny_oneformer_dir(tmp_path_factory))
    assert prov["revision"].startswith("sha256:") and len(prov["revision"]) == len("sha256:") + 16
    assert prov["class_ids"] == [3, 13, 29]
    assert oneformer.processor.class_info_file is None  # never fetches the Hub's class-info JSON


def test_segformer_same_interface(tmp_path_factory):
    seg = make_segmenter(
        f"segformer:{tiny_segformer_dir(tmp_path_factory)}", device="cpu", class_ids="3,13,29,6"
    )
    assert isinstance(seg, SegFormerSegmenter)
    frames = corridor_frames(3, seed=2)
    maps = seg.semantic_maps(frames)
    masks = seg.traversable_masks(frames)
    assert [m.shape for m in maps] == [(48, 64)] * 3
    for m, mask in zip(maps, masks, strict=True):
        np.testing.assert_array_equal(mask, np.isin(m, [3, 6, 13, 29]))
    assert len(np.unique(np.concatenate([m.ravel() for m in maps]))) > 1


def test_precomputed_mask_folder_conventions_and_errors(tmp_path):
    frame = np.zeros((48, 64, 3), np.uint8)
    (tmp_path / "traj").mkdir()
    binary = np.zeros((48, 64), bool)
    binary[30:, 10:50] = True
    Image.fromarray(np.repeat((binary * 255).astype(np.uint8)[..., None], 3, -1)).save(
        tmp_path / "traj/0.png"
    )  # RGB 0/255
    Image.fromarray(binary.astype(np.uint8)).save(tmp_path / "traj/1.png")  # L 0/1
    wide = np.zeros((48, 80), bool)
    wide[:, 8:72] = binary  # source-size mask: the 4:3 centre crop keeps columns 8..71
    Image.fromarray(wide.astype(np.uint8) * 255).save(tmp_path / "traj/2.png")
    Image.fromarray(np.zeros((10, 10), np.uint8)).save(tmp_path / "traj/3.png")
    folder = make_segmenter(f"masks:{tmp_path}")
    assert isinstance(folder, PrecomputedMaskFolder)
    masks = folder.traversable_masks([frame] * 3, keys=["traj/0", "traj/1", "traj/2"])
    for mask in masks:
        np.testing.assert_array_equal(mask, binary)
    with pytest.raises(
        SegmentationError, match=r"traj/9\.png: precomputed mask for frame 'traj/9' not found"
    ):
        folder.traversable_masks([frame], keys=["traj/9"])
    with pytest.raises(
        SegmentationError, match=r"traj/3\.png: mask is 10x10 \(HxW\); expected the frame's 48x64"
    ):
        folder.traversable_masks([frame], keys=["traj/3"])
    with pytest.raises(SegmentationError, match="need one frame key per image"):
        folder.traversable_masks([frame])


def test_make_segmenter_specs(tmp_path):
    assert isinstance(make_segmenter("none"), EmptyMaskSegmenter)
    assert make_segmenter("none").traversable_masks([np.zeros((4, 6, 3), np.uint8)])[0].shape == (4, 6)
    with pytest.raises(ValueError, match="unknown segmenter spec 'mask2former:x'"):
        make_segmenter("mask2former:x")
    with pytest.raises(ValueError, match="needs a folder"):
        make_segmenter("masks:")
    with pytest.raises(FileNotFoundError, match="does-not-exist"):
        make_segmenter(f"masks:{tmp_path / 'does-not-exist'}")


def test_none_segmenter_is_documented_and_recorded_as_placeholder():
    """Item 4: 'none' masks are every pixel NON-traversable, and say so."""
    assert "'none' (placeholder masks: every pixel NON-traversable" in SEGMENTER_SPEC_HELP
    placeholder = make_segmenter("none")
    assert not placeholder.traversable_masks([np.full((4, 6, 3), 200, np.uint8)])[0].any()
    record = mask_source_of_provenance(placeholder.provenance())
    assert record["backend"] == schema.PLACEHOLDER_MASK_BACKEND and record["placeholder"] is True
    with pytest.raises(schema.SchemaError, match="placeholders"):
        schema.require_real_masks(schema.dataset_features(4, 6, 0.25, record))


def test_uncached_hub_model_says_how_to_get_it(monkeypatch):
    """Item 10: offline, a model id that is not in the cache gives a clear error, not transformers' OSError."""
    import socket

    def refuse(*args, **kwargs):
        raise OSError("network access attempted")

    monkeypatch.setattr(socket.socket, "connect", refuse)
    model = "nonexistent-org/oneformer-not-cached"
    with pytest.raises(ModelNotAvailableError) as error:
        OneFormerSegmenter(model, device="cpu")
    message = str(error.value)
    assert message.startswith(f"oneformer model '{model}' is not in the local Hugging Face cache")
    for hint in (
        f"huggingface-cli download {model}",
        f"hf download {model}",
        "--segmenter oneformer:DIR",
        "segformer[:MODEL_ID_OR_DIR]",
        "masks:PNG_FOLDER",
    ):
        assert hint in message
    assert isinstance(error.value, OSError) and isinstance(
        error.value.__cause__, OSError
    )  # transformers' error, chained
    with pytest.raises(
        ModelNotAvailableError, match=r"segformer model folder '/no/such/folder' does not exist"
    ):
        SegFormerSegmenter("/no/such/folder", device="cpu")


def _clip_tokenizer(final_ids: list[int]):
    """A tiny CLIP BPE tokenizer that knows only the task prompt: 'the task is semantic' becomes
    <start> the task is seman tic <end>, with ``final_ids`` for the five word pieces."""
    from transformers import CLIPTokenizer

    pieces = ["the</w>", "task</w>", "is</w>", "seman", "tic</w>"]
    merges = [
        "t h",
        "th e</w>",
        "t a",
        "ta s",
        "tas k</w>",
        "i s</w>",
        "s e",
        "se m",
        "sem a",
        "sema n",
        "t i",
        "ti c</w>",
    ]
    parts = [
        "t",
        "h",
        "e</w>",
        "a",
        "s",
        "k</w>",
        "i",
        "s</w>",
        "e",
        "m",
        "n",
        "c</w>",
        "th",
        "ta",
        "tas",
        "se",
        "sem",
        "sema",
        "ti",
    ]
    vocab = {
        "<|startoftext|>": 49406,
        "<|endoftext|>": 49407,
        **{p: 100 + k for k, p in enumerate(parts)},
        **dict(zip(pieces, final_ids, strict=True)),
    }
    return CLIPTokenizer(vocab=vocab, merges=[tuple(m.split()) for m in merges])


def _model_copy(source, folder):
    folder.mkdir()
    for path in source.iterdir():
        (folder / path.name).write_bytes(path.read_bytes())
    return folder


def test_task_token_ids_are_checked_against_the_checkpoints_tokenizer(tmp_path, tmp_path_factory):
    """Item 12: a folder with a tokenizer that encodes the prompt otherwise fails loudly; a matching one
    (the CLIP ids) loads; a folder without one loads unchecked."""
    model = tiny_oneformer_dir(tmp_path_factory)
    other = _model_copy(model, tmp_path / "other_vocab")
    _clip_tokenizer([518, 10549, 533, 3000, 1550]).save_pretrained(other)  # 'seman' is 3000 here, not 29119
    with pytest.raises(TaskTokenMismatchError) as error:
        OneFormerSegmenter(str(other), device="cpu")
    message = str(error.value)
    assert message.startswith(
        f"{other}: its tokenizer encodes the OneFormer task prompt 'the task is semantic' as "
        "[49406, 518, 10549, 533, 3000, 1550, 49407]"
    )
    assert "[49406, 518, 10549, 533, 29119, 1550, 49407]" in message

    clip = _model_copy(model, tmp_path / "clip_vocab")
    _clip_tokenizer([518, 10549, 533, 29119, 1550]).save_pretrained(clip)
    assert OneFormerSegmenter(str(clip), device="cpu").task_token_check == "matched"
    assert OneFormerSegmenter(str(model), device="cpu").task_token_check == "no tokenizer"
