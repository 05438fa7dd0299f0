"""What a step and a session show a runner or a coach: loading features, per-step figures, the session."""
