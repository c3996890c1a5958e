"""The mission service: pre-flight, the tick loop on vehicle time, safety, outputs, replay."""
