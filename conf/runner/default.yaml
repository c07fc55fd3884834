name: default
description: "iterations x steps; plant reset between iterations, learned state carried over"
iterations: 1
steps: 150
reset: reset        # reset (ILC-style) | continuous (the state carries over)
progress: auto      # auto | always | never
cache_dir: runs/.cache   # offline designs keyed by a hash of plant + uncertainty + method; null: no cache
