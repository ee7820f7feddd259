"""The running console: settings, CLI, real-time loop, runs, storage, API, live view, analysis."""
