"""The work a request asks for: noise building, cost estimates, evaluation, the scheduler."""
