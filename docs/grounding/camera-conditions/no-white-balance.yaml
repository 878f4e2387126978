thresholds:
  white_balance:
    enabled: false
