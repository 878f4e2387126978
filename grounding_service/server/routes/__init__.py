"""One router per resource: grounding, sessions, health."""
