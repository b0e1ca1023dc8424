"""The inference runtime (torch-free): preprocessing (image resize, point pyramid, patches), the inference
spec and the ONNX bundle, the stage graphs (onnxruntime, stage 2 split at its GaussianSplat node), matching,
pose estimation and acceptance, the engine (``grip.Registrar``), the response JSON and the evaluation
protocol both ``grip eval`` paths share. Builds on the core (geometry, io, errors, metrics, pnp, splat);
never imports the data side or the command line."""
