# A hand-started graph in real time, set as `smartbeam run --mode realtime` sets it
# (a test compares the two). Give this file after the others on every node's command
# line: rcl takes a node's own section over `/**` whatever the order, and of two
# files with the same node section the later one, so a global `-p mode:=realtime`
# would lose to plant.yaml's `plant_node: mode: lockstep`; this file does not.
plant_node:
  ros__parameters:
    mode: realtime
    qos_depth: 10000              # keep-last 10 s of samples: publishing never blocks
    realtime_priority: 20         # SCHED_FIFO where permitted (CAP_SYS_NICE), else a warning
    cpu_dma_latency: 0            # CPUs kept out of idle states during a run (root), else a warning
    use_sim_time: false
controller_node:
  ros__parameters:
    qos_depth: 10000
    realtime_priority: 20
    use_sim_time: false
disturbance_node:
  ros__parameters:
    trigger: timer                # its own wall-clock timer, aligned to the plant's t0
    qos_depth: 10000
    realtime_priority: 20
    use_sim_time: false
recorder_node:
  ros__parameters:
    qos_depth: 10000
    use_sim_time: false
