"""Virtual testbed: simulated plant and shipped reference inputs."""
