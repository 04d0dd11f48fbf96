# "No physics gap": the sim's visuals with the target's physics (MultibodyPlant).
extends: sim
name: sim_no_physics_gap
shifts: {physics: target}
