"""Developer tools and diagnostics around the model, run from the checkout as ``python -m tools.X`` (not an
installed package): ``publish`` (a checkpoint -> committed weights + card), ``grad_coherence`` and
``weight_displacement`` (the one-minute optimisation proxies), ``match_check`` / ``collapse_check`` (matching
and feature-collapse diagnostics), ``branch_run`` and ``steptime`` (the time of a training step)."""
