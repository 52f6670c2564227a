"""sim: MuJoCo stands in for the Go2's hardware (motors, IMU, odometry, camera, world), nothing else.

robot/
    constants        XML paths, joint / actuator / sensor / camera names (the one place)
    mujoco_gl        imports mujoco with MUJOCO_GL=egl chosen first (the only mujoco import)
    model            MjSpec: the copied Go2 + IMU, foot-touch sensors, head camera, people, walls
    world            Go2World: model + data, name-based motor maps, ground truth, fall check, people
    world_objects    PersonBody (mocap capsule with person/group ids), StaticBox
    motor_driver     MotorDrivers: LowCmd bytes (CRC-checked) -> PD torque every physics step, watchdog
    lowlevel         SimLowLevel: firmware_bridge.firmware.lowlevel.LowLevel over the world (LowCmd in, LowState out)
    truth_estimator  TruthBaseEstimator: the odometry channel as the gait's state estimator
    direct_link,
    sim_robot        SimRobot: world + the unchanged firmware (node, runtime, TrotGait), one tick = 2 ms
sensors/
    camera_config,
    camera           RgbdCamera: headless RGB + ray depth (m) + ground-truth person/group boxes
    record           `sgnav sim --record`: an RGB-D sequence from a sim run
    perception_check position error of box -> robot-frame projection on real renders
crowd/
    replay           CrowdReplay: ETH/UCY tracks (edge.replay.crowd), Catmull-Rom between annotations, as capsules
    contact          CrowdContact: robot geoms touching people's capsules (exact distances)
    scenario         Scenario files (sim/scenarios/*.json) and the suite's draw
    car_loop         the car-model crowd loop of `sgnav bench gvo` (NumPy only, no physics)
episodes/
    episode          the one closed loop: edge-run's pipeline against the Go2, lockstep on the sim clock
    hosts            the host end of an episode: the command stream on CAN or (serial faults) MAVLink
    metrics          collisions (at fault / other), group splits, group space, distances
    tasks            episodes as tasks: here, in local processes or on Ray
    edge_backend     MujocoBackend: what `edge-run --sim` finds under the `sgnav.sim` entry point
    topdown          run-folder PNG
faults/              spec, plan, wire, serial, perception, clock: seeded fault injection
suites/
    suite            `sgnav sim --suite`
    fault_suite      `sgnav sim --suite --faults SPEC`
    soak             `sgnav sim --soak MINUTES`
    bench_gait       `sgnav sim --bench gait`
    bench_budget     `sgnav bench budget`: the whole pipeline in real time against a simulated crowd
cli                  `sgnav sim` (dispatched by training.cli)

sim/assets (the Go2 model) and sim/scenarios (scenario files) are data, not packages.
Nothing outside sim/ imports mujoco; edge and firmware_bridge import without it.
"""
