"""The paper's five experiments and the runtime table."""
