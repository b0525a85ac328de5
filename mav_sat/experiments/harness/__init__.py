"""The machinery of experiments: ``sweep`` (tasks, atomic results, resume; local or Ray),
``provenance`` (benchmark results stored with their command and commit), ``results_table``
(the README's table, made from the files it cites), ``firmware`` and ``netns`` (real PX4 SIH /
ArduCopter SITL in a private network namespace), ``mission`` (N controllers around the fake
sitl or real autopilots)."""
