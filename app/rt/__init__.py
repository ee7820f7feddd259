"""Real-time side of the console: the loop thread, the recorder, the live broadcaster."""
