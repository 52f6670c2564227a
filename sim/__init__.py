"""sim: MuJoCo stands in for the Go2's hardware (motors, IMU, odometry, camera, world), nothing else.

    go2_constants    XML paths, joint / actuator / sensor / camera names (the one place)
    mujoco_gl        imports mujoco with MUJOCO_GL=egl chosen first (the only mujoco import)
    go2_model        MjSpec: the copied Go2 + IMU, foot-touch sensors, head camera, people, walls
    go2_world        Go2World: model + data, name-based motor maps, ground truth, fall check, people
    motor_driver     MotorDrivers: LowCmd bytes (CRC-checked) -> PD torque every physics step, watchdog
    sim_lowlevel     SimLowLevel: firmware_bridge.firmware.lowlevel.LowLevel over the world (LowCmd in, LowState out)
    truth_estimator  TruthBaseEstimator: the odometry channel as the gait's state estimator
    camera_config,
    camera           RgbdCamera: headless RGB + ray depth (m) + ground-truth person/group boxes
    world_objects    PersonBody (mocap capsule with person/group ids), StaticBox
    direct_link,
    sim_robot        SimRobot: world + the unchanged firmware (node, runtime, TrotGait), one tick = 2 ms
    bench_gait       `sgnav sim --bench gait`
    crowd            CrowdReplay: ETH/UCY tracks (edge.replay.crowd), Catmull-Rom between annotations, as capsules
    crowd_perception GroundTruthTracker: entities and linked groups from the sim's people
    crowd_contact    CrowdContact: robot geoms touching people's capsules (exact distances)
    scenario         Scenario files (sim/scenarios/*.json) and the suite's draw
    episode_metrics  collisions (at fault / other), group splits, group space, distances
    closed_loop      run_episode: edge GVO -> CanHost -> CAN virtual -> firmware -> gait -> MuJoCo
    topdown, suite   run-folder PNG; `sgnav sim --suite`
    edge_sim         run_edge_sim: edge-run's pipeline against the Go2, lockstep on the sim clock
    edge_backend     MujocoBackend: what `edge-run --sim` finds under the `sgnav.sim` entry point
    car_crowd        the car-model crowd loop of `sgnav bench gvo` (NumPy only, no physics)
    bench_budget     `sgnav bench budget`: the whole pipeline in real time against a simulated crowd
    cli              `sgnav sim` (dispatched by training.cli)

Nothing outside sim/ imports mujoco; edge and firmware_bridge import without it.
"""
