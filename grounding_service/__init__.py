"""Language-grounded target resolution: description -> prompts -> boxes -> filtering -> verification -> z_t."""
