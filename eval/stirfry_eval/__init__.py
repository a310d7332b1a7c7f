"""Evaluation: the LeRobot env config `stirfry` (`lerobot_env`), the displacement-success evaluation
`stirfry-eval` (`cli`: cases, methods, running, scoring, plots, results) and `make demo` (`demo`)."""
