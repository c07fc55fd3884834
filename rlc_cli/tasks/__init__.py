"""Tasks: workflows that compose configs and run experiments (`rlc bench`, `rlc reproduce`). Layering: `cli` above
`tasks` above `runner` above `sinks` / `analysis`; a task may import any layer below it, `analysis` never imports a
task (it computes from run directories and plain data)."""
