"""Seeded StirFry-v1 rollouts' fingerprints: every step's observation and info, and the final particles and
joints. `python tests/data/stirfry_fingerprint.py CONTENT SEED [CONTENT SEED ...]` -> a line per rollout: steps,
cycle, success, spill, SHA-256."""
import hashlib, sys
import numpy as np
from stirfry_tasks.motions import scripted_stir_fry
from stirfry_tasks.rollout import TaskRollout

actions = scripted_stir_fry(n_cycles=3)[0]
for content, seed in zip(sys.argv[1::2], sys.argv[2::2]):
    h = hashlib.sha256()
    with TaskRollout(content=content, num_particles=120, camera_hz=None, max_episode_steps=len(actions) + 1) as r:
        obs, info = r.reset(seed=int(seed))
        for a in actions:
            obs, info = r.step(a)
            h.update(obs.tool_poses.tobytes()); h.update(obs.environment_state.tobytes())
            h.update(np.float64([info.spatula_wok_force, info.content_reach, info.cycle, info.success, info.spill_count,
                                 info.heat_exposure_cv, info.heat_touched_recent, info.heat_longest_contact_s,
                                 info.mixing_index]).tobytes())
        h.update(r.task.particles.positions_np().tobytes()); h.update(r.joints()[0].tobytes())
        h.update(np.float64(r.completed_cycle_maxima(info)).tobytes())
    print(len(actions), info.cycle, info.success, info.spill_count, h.hexdigest())
