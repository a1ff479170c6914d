"""The suite's performance measurements (``bench perf``), one module per subject.

- :mod:`bench.perf.judge`: the hold test's time per grasp, by stage
  (:func:`~bench.perf.judge.judge_breakdown`) and against a bare ``mj_step``
  (:func:`~bench.perf.judge.judge_timing`);
- :mod:`bench.perf.end_to_end`: ``bench run --methods gt`` with 1 and 2 workers
  (:func:`~bench.perf.end_to_end.end_to_end`);
- :mod:`bench.perf.latency`: methods' ``predict`` time at batch 1
  (:func:`~bench.perf.latency.method_latency`);
- :mod:`bench.perf.synthesis`: where grasp-synthesis time goes, yield against step
  count, validated grasps per CPU-second.

``bench perf`` (no argument) reports, each on this machine in this one invocation (so
ratios between its lines are side by side; absolute numbers move with the machine's load):

1. **Where the judge's CPU time goes** (:func:`~bench.perf.judge.judge_breakdown`):
   CPU-seconds per grasp of each stage -- preparation (input checks, penetration gate,
   hand depth, squeeze targets), scene compilation, simulation, Q1, diversity -- on
   ``n`` grasps of each object of ``root``, one thread, a fresh interpreter per object.
2. **Judge vs bare** ``mj_step`` (:func:`~bench.perf.judge.judge_timing`): the
   simulation's seconds per grasp against the bare ``mj_step`` cost of the same scenes
   times the steps of a full-length grasp (settle + 6 x hold): what the early exits,
   early success and the settle's early end save.
3. **End to end** (:func:`~bench.perf.end_to_end.end_to_end`): ``bench run --methods gt``
   on ``root`` with at most ``n`` grasps per (object, scale), metrics included, in a fresh
   interpreter with 1 and then 2 workers: CPU-seconds per grasp (the driver and its
   workers, from ``getrusage``) and the wall-clock throughput ratio of 2 workers to 1.
4. **DGTR vs the 16-pass UniDexGrasp** (:func:`~bench.perf.latency.method_latency`):
   batch-1 ``predict`` time of DGTR (one forward pass, no AB-TTA) and UniDexGrasp with
   16 passes (no TTA), one thread, on the first ``mini:test`` object.

``--baseline REV`` repeats 1 and 3 on git revision ``REV`` (a temporary worktree),
alternating with this tree so both see the same load, and prints current / baseline
ratios.
"""
