"""Silhouette extraction: closed-form cases on synthetic images, and the IoU against the
synthetic studio's exact silhouettes."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from hulltrack.recon.silhouette import (
    SilhouetteConfig,
    clean_mask,
    extract_silhouette,
    subtract_background,
)

H, W = 120, 160


def _plate(rng, sigma=0.8):
    # a textured, slightly bluish grey plate with a horizontal brightness gradient
    base = np.array([150.0, 155.0, 165.0]) * np.linspace(0.8, 1.1, W)[None, :, None]
    tex = cv2.GaussianBlur(rng.normal(0, 8, size=(H, W)).astype(np.float32), (0, 0), 2)
    return np.clip(base * (1 + tex[..., None] / 150) + rng.normal(0, sigma, (H, W, 3)), 0, 255)


def _u8(x):
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def _disk(cx, cy, r):
    yy, xx = np.mgrid[0:H, 0:W]
    return (xx - cx) ** 2 + (yy - cy) ** 2 <= r ** 2


def test_coloured_object_on_noisy_plate(rng):
    plate = _plate(rng)
    truth = _disk(80, 60, 25) | (np.abs(np.arange(W) - 40)[None, :] < 4) & (np.arange(H)[:, None] > 30)
    img = plate.copy()
    img[truth] = (180, 60, 50)
    img = img + rng.normal(0, 2.5, img.shape)
    mask = extract_silhouette(_u8(img), _u8(plate))
    assert mask.dtype == bool and mask.shape == (H, W)
    iou = (mask & truth).sum() / (mask | truth).sum()
    assert iou > 0.98


def test_soft_shadow_is_background_but_dark_object_is_not(rng):
    plate = _plate(rng)
    yy, xx = np.mgrid[0:H, 0:W]
    # a soft shadow: every channel scaled by one factor, down to 0.45 at its centre
    factor = 1 - 0.55 * np.exp(-((xx - 60) ** 2 + (yy - 70) ** 2) / (2 * 20.0 ** 2))
    shadowed = plate * factor[..., None] + rng.normal(0, 2.5, plate.shape)
    mask = extract_silhouette(_u8(shadowed), _u8(plate))
    assert mask.sum() == 0
    # the same region far darker than any shadow (alpha 0.2) is foreground
    dark = plate.copy()
    inside = _disk(60, 70, 15)
    dark[inside] *= 0.2
    mask = extract_silhouette(_u8(dark + rng.normal(0, 2.5, plate.shape)), _u8(plate))
    assert (mask & inside).sum() / inside.sum() > 0.97 and (mask & ~inside).sum() < 30
    # a naive |I - B| threshold would have taken the shadow
    naive = np.linalg.norm(shadowed - plate, axis=2) > 15
    assert naive.sum() > 500


def test_clean_up_drops_specks_keeps_parts_and_fills_holes():
    m = np.zeros((H, W), bool)
    m[20:100, 40:80] = True          # the body
    m[50:53, 55:58] = False          # a 9-pixel hole: filled
    m[30:40, 95:105] = True          # a separate hand (100 px): kept
    m[5, 5] = m[110, 150] = True     # specks: dropped
    m[10:12, 140:142] = True         # 4 px speck: dropped
    # morphology off: components and holes alone decide
    cfg = SilhouetteConfig(open_size=0, close_size=0, min_area=20 / (H * W), keep_fraction=0.02,
                           max_hole=50 / (H * W))
    out = clean_mask(m, cfg)
    expect = np.zeros((H, W), bool)
    expect[20:100, 40:80] = True
    expect[30:40, 95:105] = True
    np.testing.assert_array_equal(out, expect)
    # a big hole (a real gap between arm and body) stays open
    m2 = expect.copy()
    m2[40:60, 50:70] = False
    out2 = clean_mask(m2, cfg)
    assert not out2[40:60, 50:70].any()
    # the default opening cuts a one-pixel line off the body, and moves no straight edge
    m3 = expect.copy()
    m3[60, 80:120] = True
    out3 = clean_mask(m3)
    assert not out3[60, 82:120].any()
    assert out3[21:99, 40:80].all() and not out3[:, :40].any()


def test_colour_cue_finds_skin_missed_by_subtraction(rng):
    plate = _plate(rng)
    skin = _disk(70, 60, 18)
    img = plate.copy()
    img[skin] = (205, 150, 120)
    img = _u8(img + rng.normal(0, 2.0, img.shape))
    # make subtraction blind on purpose: a huge chroma threshold and brightness window
    blind = {"chroma_threshold": 500.0, "shadow_min": 0.01, "highlight_max": 50.0}
    assert not extract_silhouette(img, _u8(plate), SilhouetteConfig(**blind)).any()
    found = extract_silhouette(img, _u8(plate), SilhouetteConfig(**blind, use_color=True))
    assert (found & skin).sum() / (found | skin).sum() > 0.95
    # a skin-coloured patch of the plate itself is not the subject
    plate2 = plate.copy()
    plate2[skin] = (205, 150, 120)
    img2 = _u8(plate2 + rng.normal(0, 2.0, plate.shape))
    assert not extract_silhouette(img2, _u8(plate2), SilhouetteConfig(**blind, use_color=True)).any()


def test_bad_input():
    with pytest.raises(ValueError, match="same"):
        subtract_background(np.zeros((4, 5, 3), np.uint8), np.zeros((4, 6, 3), np.uint8))
    with pytest.raises(ValueError):
        SilhouetteConfig(shadow_min=1.2)


def test_iou_against_exact_silhouettes_of_the_studio():
    """Mean IoU per view >= 0.97 on the default studio and noise level (512x384, 8 views)."""
    from hulltrack.motion.procedural import procedural_motion
    from hulltrack.recon.camera import ring_rig
    from hulltrack.tools.studio import BodyModel, StudioRenderer, place_motion

    cams = ring_rig(8, size=(512, 384))
    renderer = StudioRenderer(cams, seed=3)
    plates = {c.name: renderer.background(c.name) for c in cams}
    ious = {c.name: [] for c in cams}
    for action, frames in (("walk", (4, 17)), ("jog", (9,)), ("wave_both", (20,))):
        motion = place_motion(procedural_motion(action, 24, seed=1))
        body = BodyModel(motion.skeleton)
        for f in frames:
            fr = renderer.render(body, motion.poses[f], motion.root[f], f)
            for c in cams:
                est = extract_silhouette(fr.images[c.name], plates[c.name])
                true = fr.silhouettes[c.name]
                assert true.sum() > 2000
                ious[c.name].append((est & true).sum() / (est | true).sum())
    means = {k: float(np.mean(v)) for k, v in ious.items()}
    assert min(means.values()) >= 0.97, means
