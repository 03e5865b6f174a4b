reward:
  progress: 1.0
  tracking: 0.5
  heading: 0.1
  formation: 0.2
  effort: 0.01
  success: 50.0
  failure: 50.0
