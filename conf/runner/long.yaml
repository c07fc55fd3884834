name: long
description: "10 iterations of 300 steps (30 s each), learning carried over"
iterations: 10
steps: 300
reset: reset
progress: auto
cache_dir: runs/.cache
