"""Developer tools and diagnostics around the model, not the model itself (run as ``python -m tools.X``):
``publish`` (a checkpoint -> committed weights + card), ``match_check`` / ``collapse_check`` (matching and
feature-collapse diagnostics), ``steptime`` (the time of a training step), and ``toydata`` (the analytic toy
room: test fixtures and the pair ``grip export`` traces its graphs on; numpy + grip only)."""
