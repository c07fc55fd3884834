name: none
description: "No parameter set: the method learns from measured trials with a fixed, wrong model (SQP-ILC)"
