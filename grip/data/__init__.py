"""The data side (torch-free): dataset readers (7-Scenes, TUM RGB-D, SUN3D, RGB-D Scenes V2), depth fusion and
the benchmark builder (``grip data prepare``), ground-truth correspondences, planarity statistics, the
synthetic room generator (``grip.data.synth``), the analytic toy room of the tests and the export trace
(``grip.data.toy``) and the real sample pair the checkout ships (``grip.data.samples``). Builds on the core
(geometry, io, errors); never imports the runtime or the command line."""
