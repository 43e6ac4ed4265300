"""Training of the learned parts (issue 18: outside ``controllers``, which they build on).

They need the benchmark's rollout and output helpers (``semnav_bench``), which build on the
controllers, so they sit above both: ``semnav_env`` <- ``controllers`` <- ``semnav_bench`` <-
``training``.

* ``python -m training.navigation``: PPO end-to-end navigation (``controllers.rl_navigation``);
* ``python -m training.coordination``: the learned coordination policy
  (``controllers.learned``).
"""
