"""The fine-term candidates (graft_models/fine.py): the fine lookup's specification and
that a candidate without fine terms is graft-cpu exactly."""

import pytest
import torch

from graft_models.fine import FineConfig, FineStereo, candidates, census_codes, fine_disparity, fine_lookup
from graft_models import graft_cpu
from graft_models.corr import correlation_volume, lookup
from graft_models.model import GraftStereo


def test_fine_lookup_is_corrblock1d_on_the_all_pairs_volume():
    g = torch.Generator().manual_seed(0)
    fl, fr = torch.randn(2, 8, 5, 23, generator=g), torch.randn(2, 8, 5, 23, generator=g)
    disp = torch.rand(2, 1, 5, 23, generator=g) * 30 - 3  # some taps fall outside
    got = fine_lookup(fl, fr, disp, 3, 8 ** -0.5)
    want = lookup([correlation_volume(fl, fr)], disp, 3)
    assert torch.allclose(got, want, atol=1e-5)


def test_census_score_is_one_minus_normalised_hamming():
    g = torch.Generator().manual_seed(1)
    img = torch.rand(1, 3, 16, 24, generator=g) * 255
    codes = census_codes(img, 2, 5)
    assert codes.shape == (1, 24, 8, 12) and set(codes.unique().tolist()) <= {-1.0, 1.0}
    bits = codes > 0
    a, b = bits[0, :, 3, 5], bits[0, :, 3, 2]
    hamming = (a ^ b).sum().item()
    score = fine_lookup(codes, codes, torch.full((1, 1, 8, 12), 3.0), 0, 1 / 24)[0, 0, 3, 5]
    assert score.item() == pytest.approx(1 - 2 * hamming / 24, abs=1e-6)


def test_fine_disparity_nearest_in_fine_pixels():
    d = torch.tensor([[[[1.0, 2.5]]]])
    assert fine_disparity(d, 2).tolist() == [[[[2.0, 2.0, 5.0, 5.0], [2.0, 2.0, 5.0, 5.0]]]]


def test_base_candidate_is_graft_cpu():
    torch.manual_seed(0)
    ref = GraftStereo(graft_cpu()).eval()
    fine = FineStereo(FineConfig("base", graft_cpu())).eval()
    fine.load_state_dict(ref.state_dict())
    left = torch.rand(1, 3, 64, 128) * 255
    right = torch.roll(left, -8, dims=3)
    init = torch.rand(1, 1, 64, 128) * 10
    with torch.no_grad():
        a = ref(left, right, init, iters=3)
        b = fine(left, right, init, iters=3)
    assert all(torch.equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("name", sorted(candidates()))
def test_candidates_run_and_train(name):
    torch.manual_seed(0)
    model = FineStereo(candidates()[name]).train()
    left = torch.rand(2, 3, 64, 128) * 255
    out = model(left, torch.roll(left, -4, dims=3), torch.rand(2, 1, 64, 128) * 8, iters=2)
    assert len(out) == 2 and out[-1].shape == (2, 1, 64, 128)
    out[-1].mean().backward()
    assert model.update_block.encoder.convc1.weight.grad is not None


def test_damping_scales_the_steps_past_after_and_settles_the_answer():
    """graft_models.anytime.Damping (CONTRACT.md §4): steps before `after` are whole, step
    `after + k` makes rate^(k+1) of its change; with rate 0 the answer stops moving (the
    disparity and the hidden states that make the upsampling mask), with none it is the
    undamped loop's exactly."""
    import torch
    from graft_models.anytime import Damping
    from graft_models.fine import FineStereo, candidates

    d = Damping(2, 0.5)
    assert [d.scale(i) for i in range(5)] == [1.0, 1.0, 0.5, 0.25, 0.125]
    torch.manual_seed(0)
    model = FineStereo(candidates()["census2"]).eval()
    h, w = 64, 128
    left, right = torch.rand(1, 3, h, w) * 255, torch.rand(1, 3, h, w) * 255
    init = torch.full((1, 1, h, w), 8.0)
    with torch.no_grad():
        plain = model(left, right, init, iters=5, return_all={2, 5})
        frozen = model(left, right, init, iters=5, return_all={2, 5}, damping=Damping(2, 0.0))
        none = model(left, right, init, iters=5, return_all={2, 5}, damping=None)
    assert torch.equal(frozen[0], plain[0])
    assert torch.equal(frozen[1], frozen[0])
    assert not torch.equal(plain[1], plain[0])
    assert all(torch.equal(a, b) for a, b in zip(none, plain))


def test_checkpoints_round_trip_and_the_old_format_name_still_loads(tmp_path):
    """save_fine writes graft-fine-checkpoint; the committed checkpoints' older name
    (graft-probe-checkpoint, config under probe_config) loads the same model."""
    import json

    import torch
    from graft_models.fine import FINE_FORMAT, FineStereo, candidates, is_fine_checkpoint, load_any, save_fine

    torch.manual_seed(0)
    model = FineStereo(candidates()["census2"]).eval()
    new, old = tmp_path / "new.pth", tmp_path / "old.pth"
    save_fine(model, str(new), step=3)
    assert torch.load(new, weights_only=True)["format"] == FINE_FORMAT
    torch.save({"format": "graft-probe-checkpoint", "probe_config": json.dumps(model.fcfg.to_dict()),
                "model": model.state_dict()}, old)
    for path in (new, old):
        assert is_fine_checkpoint(str(path))
        back = load_any(str(path))
        assert type(back) is FineStereo and back.fcfg == model.fcfg
        assert all(torch.equal(a, b) for a, b in zip(back.state_dict().values(), model.state_dict().values()))
