sleep: 0.0
fail: true
