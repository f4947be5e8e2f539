"""The engine: configuration, the runner's phases, the training step, the batch stream, the
optimizer and run state. Imports no CLI and no reporting."""
