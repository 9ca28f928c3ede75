"""Live operations, the pure core: an operator's commands and the leader's mission as a
deterministic function of the commands and the steps they took effect (issue 22).

commands: the command types, parsed strictly from plain data, encoded back to it; the scripted
commands file and the run's commands.jsonl. warp: the time warp that changes the speed along a
course (speed, hold, resume). course: a course re-routed from where the leader is (waypoints,
goto, straightening before a hold). plan: the Mission (a course and a warp per segment) and
apply(), the one way a command changes it, with its feasibility check. state: the accepted
commands with their effective steps, from which a Mission is rebuilt.
"""
