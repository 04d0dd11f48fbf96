# "No visual gap": the sim's physics and planner data with the target's visuals.
extends: sim
name: sim_no_visual_gap
shifts: {visual: target}
