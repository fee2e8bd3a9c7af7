"""Issue 16 probe candidates (graft_models/fine.py): the fine lookup's specification and
that a candidate without fine terms is graft-cpu exactly."""

import pytest
import torch

from graft_models.fine import ProbeConfig, ProbeStereo, candidates, census_codes, fine_disparity, fine_lookup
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
    probe = ProbeStereo(ProbeConfig("base", graft_cpu())).eval()
    probe.load_state_dict(ref.state_dict())
    left = torch.rand(1, 3, 64, 128) * 255
    right = torch.roll(left, -8, dims=3)
    init = torch.rand(1, 1, 64, 128) * 10
    with torch.no_grad():
        a = ref(left, right, init, iters=3)
        b = probe(left, right, init, iters=3)
    assert all(torch.equal(x, y) for x, y in zip(a, b))


@pytest.mark.parametrize("name", sorted(candidates()))
def test_candidates_run_and_train(name):
    torch.manual_seed(0)
    model = ProbeStereo(candidates()[name]).train()
    left = torch.rand(2, 3, 64, 128) * 255
    out = model(left, torch.roll(left, -4, dims=3), torch.rand(2, 1, 64, 128) * 8, iters=2)
    assert len(out) == 2 and out[-1].shape == (2, 1, 64, 128)
    out[-1].mean().backward()
    assert model.update_block.encoder.convc1.weight.grad is not None
