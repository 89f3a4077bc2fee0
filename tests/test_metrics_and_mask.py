"""The metrics, the loss's choice of mode and the point of joint-StarNet's mask, on
hand-built inputs with known answers."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from model.inference.metrics import joint_metrics, joint_metrics_by_k, min_ade_fde, miss
from model.joint import JointStarNet
from model.training.losses import joint_wta_loss, scene_modes, wta_loss
from tests.fakes import SMALL

F = 30


def _line(end: tuple[float, float]) -> np.ndarray:
    """(F, 2) from the origin to ``end`` at constant speed."""
    return np.linspace(0, 1, F + 1)[1:, None] * np.asarray(end)[None]


def test_min_over_modes_takes_ade_and_fde_independently() -> None:
    gt = _line((30.0, 0.0))[None]  # (1, F, 2)
    # Mode 0: parallel 1 m to the side all the way (ADE 1, FDE 1). Mode 1: exact until the last step,
    # which is 3 m off (ADE 0.1, FDE 3). Mode 2: far away.
    m0 = gt[0] + [0.0, 1.0]
    m1 = gt[0].copy()
    m1[-1] += [0.0, 3.0]
    m2 = gt[0] + [50.0, 0.0]
    ade, fde = min_ade_fde(np.stack([m0, m1, m2])[None], gt)
    assert ade[0] == pytest.approx(0.1) and fde[0] == pytest.approx(1.0)  # the best of each, not of one mode


@pytest.mark.parametrize(("error", "speed", "missed"), [
    ((0.9, 0.0), 0.0, False), ((1.1, 0.0), 0.0, True),  # slow: 1 m along the heading
    ((1.4, 0.0), 6.2, False), ((1.6, 0.0), 6.2, True),  # halfway between 1.4 and 11 m/s: 1.5 m
    ((1.9, 0.0), 20.0, False), ((2.1, 0.0), 20.0, True),  # fast: 2 m
    ((0.0, 0.9), 20.0, False), ((0.0, 1.1), 20.0, True),  # across the heading: 1 m at any speed
])
def test_miss_rate_thresholds_in_the_ground_truth_heading(error: tuple[float, float], speed: float,
                                                         missed: bool) -> None:
    heading = np.pi / 2  # the ground truth ends heading along +y: longitudinal is y, lateral is -x
    gt = _line((0.0, 30.0))[None]
    lon, lat = error
    pred = gt.copy()[:, None]
    pred[0, 0, -1] += [-lat, lon]
    assert miss(pred, gt, np.array([heading]), np.array([speed]))[0] == missed
    # A second mode on the spot: never a miss.
    assert not miss(np.concatenate([pred, gt[:, None]], axis=1), gt, np.array([heading]), np.array([speed]))[0]


def test_wta_loss_regresses_the_mode_of_least_ade_and_labels_it() -> None:
    gt = torch.tensor(_line((30.0, 0.0)), dtype=torch.float32)[None]
    near_end = gt[0].clone()
    near_end[:-5] += torch.tensor([0.0, 2.0])  # ADE 5/3 m, FDE 0
    side = gt[0] + torch.tensor([0.0, 1.0])  # ADE 1 m, FDE 1 m: the winner by ADE
    pred = torch.stack([near_end, side])[None].requires_grad_(True)
    logits = torch.tensor([[2.0, 0.0]], requires_grad=True)
    loss, info = wta_loss(pred, logits, gt, beta=1.0)
    cls = torch.nn.functional.cross_entropy(logits.detach(), torch.tensor([1]))
    assert info["reg"] == pytest.approx(1.0, abs=1e-6) and info["cls"] == pytest.approx(float(cls), abs=1e-6)
    loss.backward()
    assert pred.grad[0, 0].abs().max() == 0 and pred.grad[0, 1].abs().max() > 0  # only the winner is pulled
    assert logits.grad[0, 1] < 0 < logits.grad[0, 0]  # and its score raised


def _two_agent_scene() -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Agent 0 is best at mode 0 (ADE 0, 1, 5 m), agent 1 at mode 1 (3, 0, 5 m): their summed
    ADE (3, 1, 10 m) makes mode 1 the scene's. A third row is a scene alone (best at mode 2)."""
    gt = torch.tensor(_line((30.0, 0.0)), dtype=torch.float32)[None].repeat(3, 1, 1)
    offsets = torch.tensor([[0.0, 1.0, 5.0], [3.0, 0.0, 5.0], [2.0, 4.0, 0.5]])  # (row, mode) lateral m
    pred = gt[:, None] + torch.stack([torch.zeros_like(offsets), offsets], dim=-1)[:, :, None, :]
    return pred.requires_grad_(True), gt, torch.tensor([0, 0, 1])


def test_scene_modes_are_the_least_summed_ade_of_each_scene() -> None:
    pred, gt, scene = _two_agent_scene()
    ade = torch.linalg.vector_norm(pred - gt[:, None], dim=-1).mean(dim=-1)
    assert ade.argmin(dim=1).tolist() == [0, 1, 2]  # each row's own
    assert scene_modes(ade, scene).tolist() == [1, 1, 2]  # the scene's


def test_joint_wta_loss_is_the_papers_at_0_and_the_scenes_at_1() -> None:
    pred, gt, scene = _two_agent_scene()
    logits = torch.zeros(3, 3, requires_grad=True)
    paper, _ = wta_loss(pred, logits, gt)
    torch.testing.assert_close(joint_wta_loss(pred, logits, gt, scene)[0], paper)
    # Scenes of one row each: the scene's mode is the row's own, whatever the weight.
    torch.testing.assert_close(joint_wta_loss(pred, logits, gt, torch.arange(3), scene_weight=0.7)[0], paper)
    loss, info = joint_wta_loss(pred, logits, gt, scene, scene_weight=1.0)
    assert info["reg"] == pytest.approx((1.0 + 0.0 + 0.5) / 3, abs=1e-6)  # agent 0 at mode 1, not its own 0
    loss.backward()
    assert pred.grad[0, 0].abs().max() == 0 and pred.grad[0, 1].abs().max() > 0  # agent 0 pulled to mode 1
    assert logits.grad[0, 1] < 0 < logits.grad[0, 0]  # and mode 1 is its label
    half, half_info = joint_wta_loss(pred.detach(), logits.detach(), gt, scene, scene_weight=0.5)
    full = joint_wta_loss(pred.detach(), logits.detach(), gt, scene, scene_weight=1.0)[0]
    torch.testing.assert_close(half, 0.5 * paper.detach() + 0.5 * full)
    assert half_info["loss"] == pytest.approx(float(half), abs=1e-6)


def test_joint_scores_are_at_least_the_per_agent_ones() -> None:
    """Per scene, one mode for all agents can do no better than each agent's own best mode; with a
    single mode the two are equal."""
    rng = np.random.default_rng(0)
    scene = np.array([0, 0, 0, 1, 1, 2])
    gt = rng.normal(size=(6, F, 2)).cumsum(axis=1)
    for modes in (1, 3):
        pred = gt[:, None] + rng.normal(size=(6, modes, F, 2))
        out = joint_metrics(pred, gt, scene, pred, np.full(6, 1.8))
        ade, fde = min_ade_fde(pred, gt)
        per_agent_ade = np.mean([ade[scene == s].mean() for s in range(3)])
        per_agent_fde = np.mean([fde[scene == s].mean() for s in range(3)])
        if modes == 1:
            assert out["minJointADE"] == pytest.approx(per_agent_ade)
            assert out["minJointFDE"] == pytest.approx(per_agent_fde)
        else:
            assert out["minJointADE"] > per_agent_ade and out["minJointFDE"] > per_agent_fde


def test_per_k_joint_metrics_average_to_the_overall_ones() -> None:
    """Scenes of 1, 2 and 3 agents: each K's figures are its scenes' alone, and their
    scene-weighted means give the overall minJointADE / minJointFDE."""
    rng = np.random.default_rng(0)
    sizes = [1, 3, 2, 3, 1, 2, 2]
    scene = np.repeat(np.arange(len(sizes)), sizes)
    r = len(scene)
    pred, gt = rng.normal(size=(r, 3, 30, 2)) * 3, rng.normal(size=(r, 30, 2)) * 3
    pred_map, width = pred + rng.normal(size=(r, 1, 1, 2)) * 20, np.full(r, 1.8)
    overall = joint_metrics(pred, gt, scene, pred_map, width)
    by_k = joint_metrics_by_k(pred, gt, scene, pred_map, width)
    assert sorted(by_k) == [1, 2, 3] and [by_k[k]["scenes"] for k in (1, 2, 3)] == [2, 3, 2]
    for name in ("minJointADE", "minJointFDE"):
        mean = sum(by_k[k][name] * by_k[k]["scenes"] for k in by_k) / overall["scenes"]
        assert mean == pytest.approx(overall[name])
    two = np.isin(scene, [2, 5, 6])
    assert by_k[2] == joint_metrics(pred[two], gt[two], scene[two], pred_map[two], width[two])
    assert by_k[1]["cross_collision"] == 0.0


def _mix_inputs(k: int = 3, d: int = SMALL.d_track) -> tuple[torch.Tensor, SimpleNamespace]:
    """One scene of K candidates: z (K, K, D), the features z^k_j of agent j in candidate k's frame
    in the order the model uses (position j is candidate j, through the context index), and the
    scene structure of a SceneBatch (all the Joint MHA reads of it)."""
    torch.manual_seed(0)
    batch = SimpleNamespace(context=torch.arange(k).expand(k, k).clone(), scene=torch.zeros(k, dtype=torch.long),
                            cand=torch.arange(k), joint_k=torch.tensor([k]))
    return torch.randn(k, k, d), batch


@pytest.mark.parametrize("residual", [False, True])
def test_with_the_mask_z_kk_reads_only_its_own_agent(residual: bool) -> None:
    k = 3
    z, batch = _mix_inputs(k)
    torch.manual_seed(1)
    masked = JointStarNet(replace(SMALL, joint_residual=residual)).eval()
    if residual:  # the zero output projection would hide everything: give it weights
        torch.nn.init.normal_(masked.joint.out_proj.weight, std=0.1)
    unmasked = JointStarNet(replace(SMALL, joint_mask=False, joint_residual=residual)).eval()
    unmasked.load_state_dict(masked.state_dict())
    with torch.no_grad():
        base_m, base_u = masked.mix(z, batch), unmasked.mix(z, batch)
        for frame in range(k):
            for agent in range(k):
                moved = z.clone()
                moved[frame, agent] += 1.0
                out_m, out_u = masked.mix(moved, batch), unmasked.mix(moved, batch)
                for cand in range(k):
                    changed_m = (out_m[cand] - base_m[cand]).abs().max() > 1e-5
                    changed_u = (out_u[cand] - base_u[cand]).abs().max() > 1e-5
                    # z^c_c after the MHA depends on the tokens z^k'_c of agent c (in every frame), only.
                    assert bool(changed_m) == (agent == cand), (frame, agent, cand)
                    assert changed_u  # without the mask every token reaches every candidate
