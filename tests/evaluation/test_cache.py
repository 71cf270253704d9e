"""Evaluations kept on disk: keyed by what the policy answers, read back only for the same question."""

import json
from pathlib import Path

import pytest
import torch

import imanip.evaluation.cache as cache_module
import imanip.evaluation.simulator as simulator
from imanip.models.digest import policy_digest
from imanip.evaluation import EVAL_SEED_BASE
from imanip.evaluation.cache import EvalCache, outputs_fingerprint
from imanip.experiment_config import EXPERIMENT_KEYS, ExperimentConfig
from imanip.evaluation.ensemble import PolicyEnsemble
from imanip.models.factory import make_policy
from imanip.evaluation.guidance import skill_instructions
from imanip.training.checkpoint import load_policy, save_policy

#: the cpu size's structure at toy widths, in fp32 (a fingerprint costs a few forward passes)
TINY = dict(voxel_size=16, patch_size=4, unet_channels=(8, 16), voxel_feat_dim=8, token_dim=32, proprio_hidden=32,
            lang_dim=32, lang_max_length=8, lang_vocab_size=256, num_latents=16, latent_dim=32, depth=2,
            latent_heads=2, latent_dim_head=16, cross_heads=1, cross_dim_head=16, decoder_up_dim=8, decoder_dim=8,
            head_hidden=64, prompt_length=4, extension_dim=4, autocast=None)
SKILL, OTHER = "open_drawer", "meat_off_grill"


def tiny_policy(seed=0):
    return make_policy("cpu", seed=seed, **TINY)


def result(episodes=2, success=0.5):
    """One skill's answer, laid out as evaluate_skills lays it out."""
    wins = [i % 2 == 0 for i in range(episodes)]
    return dict(success=success, successes=sum(wins), episodes=episodes, keyframes_mean=3.5,
                failures={"stuck": episodes - sum(wins)}, seconds_per_episode=1.0, per_episode=wins,
                per_episode_keyframes=[3] * episodes, per_episode_reason=["" if w else "stuck" for w in wins],
                fallbacks=0, per_episode_variation=[i % 3 for i in range(episodes)],
                per_episode_seed=[EVAL_SEED_BASE + i for i in range(episodes)],
                by_variation=[dict(successes=1, episodes=1)], seed_base=EVAL_SEED_BASE)


def test_the_fingerprint_is_stable_across_calls_and_a_save_load_round_trip(tmp_path):
    module = tiny_policy().train()
    first = outputs_fingerprint(module, SKILL)
    assert module.training and all(m.training for m in module.modules()), "train mode restored"
    assert first.startswith("outputs:") and outputs_fingerprint(module, SKILL) == first
    save_policy(module, tmp_path / "policy.pt")
    loaded, _ = load_policy(tmp_path / "policy.pt")
    assert outputs_fingerprint(loaded, SKILL) == first
    assert outputs_fingerprint(module, OTHER) != first, "the probe holds the skill's own instructions"


def test_a_weight_that_matters_changes_the_fingerprint_and_growth_that_does_not_keeps_it():
    module = tiny_policy()
    before, digest = outputs_fingerprint(module, SKILL), policy_digest(module)
    module.add_prompts(["new_skill"])
    module.extend(4)
    module.policy.add_heads({SKILL: skill_instructions([SKILL])[SKILL]})
    assert policy_digest(module) != digest, "growth changed the weights"
    assert outputs_fingerprint(module, SKILL) == before, "growth leaves the answers bit-identical"
    with torch.no_grad():
        next(module.policy.decoder.parameters()).add_(0.01)
    assert outputs_fingerprint(module, SKILL) == before, "the skill's episodes read its own head, not this one"
    assert outputs_fingerprint(module, OTHER) != outputs_fingerprint(tiny_policy(), OTHER)
    with torch.no_grad():
        next(module.policy.heads[SKILL].parameters()).add_(0.01)
    assert outputs_fingerprint(module, SKILL) != before


def test_evaluation_wrappers_are_fingerprinted_by_what_rebuilds_them():
    ensemble = PolicyEnsemble([tiny_policy(0), tiny_policy(1)])
    assert outputs_fingerprint(ensemble, SKILL) == f"weights:{policy_digest(ensemble)}"


def test_a_stored_result_is_read_back_only_for_the_same_question(tmp_path, monkeypatch):
    cache = EvalCache(tmp_path)
    assert cache.get("outputs:abc", SKILL, 2) is None and cache.misses == 1
    path = cache.put("outputs:abc", SKILL, 2, result())
    assert path.parent == tmp_path / SKILL and path == cache.path("outputs:abc", SKILL, 2)
    stored = json.loads(path.read_text())
    assert stored["key"]["skill"] == SKILL and stored["key"]["episodes"] == 2
    assert stored["key"]["eval_version"] == cache_module.EVAL_VERSION, "a reader sees what the file answers"
    assert cache.get("outputs:abc", SKILL, 2) == result() and cache.hits == 1
    assert EvalCache(tmp_path).get("outputs:abc", SKILL, 2) == result(), "another process reads it too"
    assert cache.get("outputs:abc", SKILL, 3) is None
    assert cache.get("outputs:abd", SKILL, 2) is None
    assert cache.get("outputs:abc", OTHER, 2) is None
    assert cache.get("outputs:abc", SKILL, 2, candidates=3) is None
    assert cache.get("outputs:abc", SKILL, 2, seed_base=EVAL_SEED_BASE + 1) is None
    monkeypatch.setattr(cache_module, "EVAL_VERSION", cache_module.EVAL_VERSION + 1)
    assert cache.get("outputs:abc", SKILL, 2) is None
    assert (cache.hits, cache.misses) == (1, 7)


def test_the_key_goes_stale_when_the_evaluation_code_or_its_settings_change(tmp_path, monkeypatch):
    cache = EvalCache(tmp_path)
    runtime = cache_module.runtime_fields(tiny_policy())
    assert runtime["device"] == "cpu" and runtime["threads"] == {"torch": 1, "blas": 1}
    cache.put("outputs:abc", SKILL, 2, result(), runtime=runtime)
    assert cache.get("outputs:abc", SKILL, 2, runtime=runtime) == result()
    # an executor setting named explicitly, or its default changed in the code, both miss
    assert cache.get("outputs:abc", SKILL, 2, runtime=runtime, executor=dict(rrt_planning_time=2.0)) is None
    defaults = cache_module.executor_settings()
    assert defaults["rrt_planning_time"] == 1.0 and defaults["planner"] == "auto"
    assert cache.get("outputs:abc", SKILL, 2, runtime=runtime, executor=dict(rrt_planning_time=1.0)) == result(), \
        "a setting at its default is the same question"
    with pytest.raises(ValueError, match=r"unknown executor settings \['rrt_time'\]"):
        cache.get("outputs:abc", SKILL, 2, executor=dict(rrt_time=2.0))
    assert cache.get("outputs:abc", SKILL, 2, runtime=dict(runtime, device="cuda:0")) is None
    assert cache.get("outputs:abc", SKILL, 2, runtime=dict(runtime, autocast="torch.bfloat16")) is None
    # the code: the executor's source, edited, is another question
    files = cache_module._code_files(SKILL)
    names = {p.name for p in files}
    assert {"executor.py", "maniskill_env.py", "rollout.py", "open_drawer.py"} <= names, names
    copy = tmp_path / "code" / "executor.py"
    copy.parent.mkdir()
    executor = next(p for p in files if p.name == "executor.py")
    copy.write_text(executor.read_text())
    monkeypatch.setattr(cache_module, "_code_files", lambda skill: [copy])
    cache_module.evaluation_code_digest.cache_clear()
    try:
        cache.put("outputs:abc", SKILL, 2, result(), runtime=runtime)
        assert cache.get("outputs:abc", SKILL, 2, runtime=runtime) == result()
        copy.write_text(executor.read_text().replace("CLOCK_SHARE = 0.5", "CLOCK_SHARE = 0.25"))
        cache_module.evaluation_code_digest.cache_clear()
        assert cache.get("outputs:abc", SKILL, 2, runtime=runtime) is None
    finally:
        cache_module.evaluation_code_digest.cache_clear()


def test_a_damaged_file_is_a_miss_with_a_warning_naming_it(tmp_path):
    cache = EvalCache(tmp_path)
    path = cache.put("outputs:abc", SKILL, 2, result())
    path.write_text('{"key": {"skill": ')
    with pytest.warns(RuntimeWarning, match=f"{path.name}.*not valid JSON"):
        assert cache.get("outputs:abc", SKILL, 2) is None
    # A file whose key fields are not the asked ones (copied, edited) is never a hit.
    other = json.loads(cache.put("outputs:xyz", SKILL, 2, result()).read_text())
    path.write_text(json.dumps(other))
    with pytest.warns(RuntimeWarning, match=f"{path.name}.*key fields \\['fingerprint'\\] are not the ones asked"):
        assert cache.get("outputs:abc", SKILL, 2) is None
    wrong = json.loads(cache.put("outputs:abc", SKILL, 2, result()).read_text())
    path.write_text(json.dumps(dict(wrong, result=dict(result(), episodes=5))))
    with pytest.warns(RuntimeWarning, match=f"{path.name}.*episodes=2.*episodes=5"):
        assert cache.get("outputs:abc", SKILL, 2) is None
    said = []
    path.write_text("[]")
    assert EvalCache(tmp_path, log=said.append).get("outputs:abc", SKILL, 2) is None
    assert len(said) == 1 and str(path) in said[0], said


@pytest.fixture
def fake_episodes(monkeypatch):
    """evaluate_skills without a simulator: the skills of each call, answers as the real one's."""
    calls = []

    def evaluate_skills(module, skills, episodes, **kwargs):
        calls.append(list(skills))
        out = {s: dict(result(episodes, success=0.5 if s == SKILL else 1.0), videos=[]) for s in skills}
        return dict(out, _seconds=1.0)

    monkeypatch.setattr(simulator, "evaluate_skills", evaluate_skills)
    return calls


def test_a_skill_is_evaluated_once_across_evaluators_sharing_a_folder(tmp_path, fake_episodes):
    said = []
    module = tiny_policy()
    first = simulator.sim_evaluator(2, cache_dir=tmp_path, log=said.append)(module, [SKILL])
    assert fake_episodes == [[SKILL]] and first[SKILL]["per_episode"] == [True, False]
    module.add_prompts(["new_skill"])  # a later stage's growth, before it trained anything
    again = simulator.sim_evaluator(2, cache_dir=tmp_path, log=said.append)(module, [SKILL, OTHER])
    assert fake_episodes == [[SKILL], [OTHER]], "the stored skill is read, the other one evaluated"
    assert again[SKILL] == dict({k: v for k, v in first[SKILL].items() if k != "videos"}, cached=True)
    assert "cached" not in again[OTHER], "an episode run now is not marked as read"
    assert again[OTHER]["success"] == 1.0 and again[OTHER]["per_episode_seed"] == [EVAL_SEED_BASE, EVAL_SEED_BASE + 1]
    assert len(said) == 1 and said[0].startswith(f"evaluation cache: {SKILL} from {tmp_path / SKILL}")
    assert sorted(p.parent.name for p in tmp_path.glob("*/*.json")) == sorted([SKILL, OTHER])
    assert "videos" not in json.loads(next((tmp_path / SKILL).glob("*.json")).read_text())["result"]


def test_without_a_folder_results_are_remembered_in_the_process_only(tmp_path, fake_episodes):
    module = tiny_policy()
    evaluate = simulator.sim_evaluator(2)
    evaluate(module, [SKILL])
    module.extend(4)
    assert evaluate(module, [SKILL])[SKILL]["success"] == 0.5 and fake_episodes == [[SKILL]]
    simulator.sim_evaluator(2)(module, [SKILL])
    assert fake_episodes == [[SKILL], [SKILL]] and not list(tmp_path.iterdir())


def test_filming_still_evaluates_a_stored_skill(tmp_path, fake_episodes):
    module = tiny_policy()
    simulator.sim_evaluator(2, cache_dir=tmp_path)(module, [SKILL])
    filmed = simulator.sim_evaluator(2, videos=1, cache_dir=tmp_path)
    filmed(module, [SKILL], stage=0, out=tmp_path / "run")
    assert fake_episodes == [[SKILL], [SKILL]]


def test_the_experiment_key_names_the_folder_or_turns_it_off(tmp_path):
    assert ExperimentConfig().eval_cache_dir(tmp_path) == tmp_path / "eval_cache"
    # "" from a recipe's dict (or --set eval_cache=) reads as unset: the default folder
    assert ExperimentConfig.from_dict(dict(EXPERIMENT_KEYS, eval_cache="")).eval_cache_dir(tmp_path) == \
        tmp_path / "eval_cache"
    assert ExperimentConfig.from_dict(dict(eval_cache="none")).eval_cache_dir(tmp_path) is None
    assert ExperimentConfig.from_dict(dict(eval_cache="shared/cache")).eval_cache_dir(tmp_path) == Path("shared/cache")
    with pytest.raises(ValueError, match=r"eval_cache must be a folder path.*got 3"):
        ExperimentConfig.from_dict(dict(eval_cache=3))
