observation:
  clearance: true
