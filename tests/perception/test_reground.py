"""Re-grounding a lost point: the object jumps while unseen; the point is found again."""

import cv2
import numpy as np

from resem3d.perception import synthetic as S
from resem3d.perception.extraction import extract_parts
from resem3d.vision.geometry import project
from resem3d.perception.reground import make_reference, reground
from resem3d.vision.segmenters import make_segmenter
from resem3d.perception.tracker import LKConfig, LKTracker, TrackState


def scene(mx, my):
    return S.Scene([S.beaker("beaker", mx, my, radius=0.035, height=0.09, color=(70, 150, 220)),
                    S.box("box", -0.15, -0.1, color=(60, 140, 70)), S.mug("mug", 0.15, 0.05)])


def test_point_is_regrounded_after_its_object_jumps():
    intr, T = S.workcell_camera(640, 480)
    a, b = (0.0, 0.0), (0.07, -0.05)                     # 8.6 cm jump in the table plane
    ra, rb = scene(*a).render(intr, T), scene(*b).render(intr, T)
    rim = lambda m: np.array([[m[0], m[1] - 0.035, 0.09]])   # noqa: E731  the beaker's near rim
    uv_a = project(rim(a), intr, T)[0][0]
    seg = make_segmenter("embedded")
    ex_a = extract_parts(ra.rgb, seg.segment(ra.rgb, ra.depth, intr), depth=ra.depth, intrinsics=intr, T_world_cam=T)
    win = (slice(int(uv_a[1]) - 3, int(uv_a[1]) + 4), slice(int(uv_a[0]) - 3, int(uv_a[0]) + 4))
    lab = max(ex_a.labels, key=lambda l: (l.mask[win].sum(), -l.area_px))   # as the service picks it
    ref = make_reference(ra.rgb, lab.mask, uv_a)

    tr = LKTracker(LKConfig(lost_after=2))
    tr.reset(cv2.cvtColor(ra.rgb, cv2.COLOR_RGB2GRAY), {"rim": uv_a}, ra.depth, intr, T, {"rim": lab.mask})
    states = [tr.update(cv2.cvtColor(rb.rgb, cv2.COLOR_RGB2GRAY), rb.depth, intr, T)[0].state for _ in range(4)]
    assert states[-1] == TrackState.LOST

    ex_b = extract_parts(rb.rgb, seg.segment(rb.rgb, rb.depth, intr), depth=rb.depth, intrinsics=intr, T_world_cam=T)
    found = reground(ref, rb.rgb, [l.mask for l in ex_b.labels])
    assert found is not None
    chosen = ex_b.labels[found.index].mask
    assert (chosen & rb.object_mask("beaker")).sum() > 0.8 * chosen.sum()
    uv_b = project(rim(b), intr, T)[0][0]
    assert np.linalg.norm(found.uv - uv_b) < 8
    tp = tr.replace("rim", found.uv, intr, T, support=chosen)
    assert tp.state == TrackState.TRACKED and np.linalg.norm(tp.position - rim(b)[0]) < 0.015
    # and it tracks on from there
    again = tr.update(cv2.cvtColor(rb.rgb, cv2.COLOR_RGB2GRAY), rb.depth, intr, T)[0]
    assert again.state == TrackState.TRACKED


def test_reground_rejects_unlike_candidates():
    rgb = np.zeros((60, 80, 3), np.uint8)
    rgb[10:30, 10:30] = (200, 30, 30)
    rgb[10:30, 50:70] = (30, 30, 200)
    red = np.zeros((60, 80), bool)
    red[10:30, 10:30] = True
    blue = np.zeros((60, 80), bool)
    blue[10:30, 50:70] = True
    ref = make_reference(rgb, red, (15.0, 12.0))
    assert reground(ref, rgb, [blue]) is None
    found = reground(ref, rgb, [blue, red])
    assert found.index == 1 and np.allclose(found.uv, (15, 12))
