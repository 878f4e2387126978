"""What the SGNav services share: the wire contract, bus configuration, errors and config loading."""
