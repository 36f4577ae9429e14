# The stand-in LES runs for a minute: longer than any time limit a test gives it.
sleep: 60.0
