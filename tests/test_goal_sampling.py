"""ViNT goal sampling from LeRobot windows."""

import pytest
import torch

from lerobot_safernav.policies.goal_sampling import gather_goal_frames, negative_partners, sample_goals

P, MAX_GOAL, HORIZON = 5, 20, 5
WINDOW = P + 1 + MAX_GOAL


def pads(batch, frames_ahead=MAX_GOAL, context_pad=0):
    is_pad = torch.zeros(batch, WINDOW, dtype=torch.bool)
    is_pad[:, P + 1 + frames_ahead :] = True
    is_pad[:, :context_pad] = True
    return is_pad


def draw(is_pad, episodes, seed=0, **kwargs):
    return sample_goals(
        is_pad,
        episodes,
        context_size=P,
        horizon=HORIZON,
        max_goal_distance=MAX_GOAL,
        min_action_distance=0,
        max_action_distance=10,
        generator=torch.Generator().manual_seed(seed),
        **kwargs,
    )


@pytest.mark.slow  # 21,000 draws for the statistics
def test_offsets_uniform_over_zero_to_twenty_with_negatives_about_one_in_21():
    batch = 21_000
    goals = draw(pads(batch), torch.arange(batch) % 7)
    counts = torch.bincount(goals.distance.long(), minlength=21)
    negatives = goals.is_negative.sum().item()
    # 1..19 are positives only; 20 is positives plus negatives (both labelled 20)
    assert abs(negatives - 1000) < 120
    for d in range(1, 20):
        assert abs(counts[d].item() - 1000) < 120, d
    assert abs(counts[20].item() - negatives - 1000) < 120
    assert counts[0].item() == 0


def test_offsets_limited_by_episode_end():
    goals = draw(pads(4000, frames_ahead=7), torch.arange(4000) % 3)
    positives = goals.distance[~goals.is_negative]
    assert positives.max().item() == 7 and positives.min().item() == 1
    assert goals.valid.all()
    # goal frames of positives are the window frames at the offset
    assert torch.equal(goals.source_frame[~goals.is_negative], P + positives.long())


def test_negatives_come_from_another_episode_and_carry_max_distance():
    episodes = torch.tensor([0, 0, 1, 1, 2, 2, 3, 3] * 50)
    goals = draw(pads(len(episodes)), episodes)
    neg = goals.is_negative
    assert neg.any()
    assert torch.all(episodes[goals.source_sample[neg]] != episodes[neg])
    assert torch.all(goals.distance[neg] == MAX_GOAL)
    assert torch.all(goals.source_frame[neg] == P)
    assert not goals.action_mask[neg].any()


def test_action_mask_is_positive_goals_within_one_to_nine():
    goals = draw(pads(5000), torch.arange(5000))
    expected = ~goals.is_negative & (goals.distance > 0) & (goals.distance < 10)
    assert torch.equal(goals.action_mask, expected)
    assert goals.action_mask.any()


def test_samples_without_full_context_or_horizon_are_invalid():
    is_pad = torch.cat([pads(1, context_pad=2), pads(1, frames_ahead=4), pads(1, frames_ahead=5)])
    goals = draw(is_pad, torch.tensor([0, 1, 2]))
    assert goals.valid.tolist() == [False, False, True]
    assert not goals.action_mask[:2].any()


def test_single_episode_batch_still_draws_negatives_from_other_samples():
    partners = negative_partners(torch.zeros(6, dtype=torch.long), 6, "cpu", torch.Generator().manual_seed(1))
    assert torch.all(partners != torch.arange(6))


def test_gather_goal_frames_picks_the_drawn_frame():
    window = (
        torch.arange(3 * WINDOW, dtype=torch.float32).reshape(3, WINDOW, 1, 1, 1).expand(3, WINDOW, 3, 2, 2)
    )
    goals = draw(pads(3), torch.tensor([0, 1, 2]), seed=3)
    frames = gather_goal_frames(window, goals)
    for i in range(3):
        assert (
            frames[i, 0, 0, 0].item() == goals.source_sample[i].item() * WINDOW + goals.source_frame[i].item()
        )


def test_episode_starts_become_valid_only_when_asked():
    pad = torch.zeros(3, 26, dtype=torch.bool)
    pad[0, :2] = True  # the episode started 3 frames ago: two context slots repeat its first frame
    pad[1, :6] = True  # impossible for the current frame (slot 5) to be padding, but must stay invalid
    pad[2, 6 + 3 :] = True  # only 3 frames ahead: no full 5-step horizon
    kwargs = dict(
        context_size=5, horizon=5, max_goal_distance=20, min_action_distance=0, max_action_distance=10
    )
    assert sample_goals(pad, None, **kwargs).valid.tolist() == [False, False, False]
    assert sample_goals(pad, None, padded_context_is_valid=True, **kwargs).valid.tolist() == [
        True,
        False,
        False,
    ]


def draw_behind(is_pad, behind, seed=0, **kwargs):
    return draw(is_pad, torch.arange(is_pad.shape[0]) % 5, seed, max_goal_behind=behind, **kwargs)


def test_goals_behind_are_context_frames_labelled_by_how_far_behind_without_action_loss():
    goals = draw_behind(pads(6000, frames_ahead=7), behind=3)
    offset = goals.source_frame - P  # where the goal frame sits relative to the current frame
    positive = ~goals.is_negative
    # offsets uniform over -3..7 (0 = negative): each of the 11 values about 6000 / 11 times
    counts = torch.bincount(offset[positive] + 3, minlength=11)
    assert counts[3].item() == 0 and abs(goals.is_negative.sum().item() - 545) < 90
    for value in (0, 1, 2, 4, 5, 6, 7, 8, 9, 10):
        assert abs(counts[value].item() - 545) < 90, value - 3
    assert torch.equal(goals.distance[positive], offset[positive].abs().float())
    assert not goals.action_mask[positive & (offset < 0)].any()
    assert torch.equal(goals.action_mask, positive & (offset > 0))  # 1..7, all below 10


def test_no_goal_behind_reaches_a_padded_context_frame():
    # the episode started 2 frames before the current one: slots 0..2 repeat its first frame
    goals = draw_behind(pads(3000, context_pad=3), behind=5, padded_context_is_valid=True)
    offset = goals.source_frame - P
    assert offset[~goals.is_negative].min().item() == -2
    assert goals.valid.all()


def test_zero_goals_behind_is_vints_sampling_draw_for_draw():
    is_pad = pads(500, frames_ahead=11)
    vint, zero = draw(is_pad, torch.arange(500) % 5, seed=4), draw_behind(is_pad, behind=0, seed=4)
    for name in ("source_sample", "source_frame", "distance", "is_negative", "valid", "action_mask"):
        assert torch.equal(getattr(vint, name), getattr(zero, name)), name


def test_goals_behind_beyond_the_context_are_refused():
    with pytest.raises(ValueError, match=r"max_goal_behind must be within 0..context_size \(5\): .*got 6"):
        draw_behind(pads(2), behind=6)


def test_contexts_without_a_horizon_train_only_the_distance_when_asked():
    is_pad = pads(4000, frames_ahead=2)  # two frames left after the current one: no 5-step horizon
    vint = draw(is_pad, torch.arange(4000) % 5)
    assert not vint.valid.any() and not vint.action_mask.any()  # ViNT's set drops the context
    kept = draw(is_pad, torch.arange(4000) % 5, distance_without_horizon=True)
    assert kept.valid.all() and not kept.action_mask.any()
    positive = ~kept.is_negative
    # the episode's last frame (2 ahead) and the one before it are goals at 2 and 1 steps
    assert set(kept.distance[positive].long().tolist()) == {1, 2}
    assert torch.equal(kept.source_frame[positive], P + kept.distance[positive].long())
    # a context with its horizon keeps the same action mask either way
    full = pads(300)
    a = draw(full, torch.arange(300) % 5, seed=2)
    b = draw(full, torch.arange(300) % 5, seed=2, distance_without_horizon=True)
    assert torch.equal(a.action_mask, b.action_mask) and torch.equal(a.valid, b.valid)
