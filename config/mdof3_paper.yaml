# Sec. 5.2 of Cao, Lu, Hou, Guo: three masses in a chain, ground -f- x1 -g- x2 -h- x3, forced at x3
# with u3 = 40 sin(5 pi t) N. Spring values from Table 5, masses and dampers from Table 6
# (Eq. 27 prints 20 N s/m for every damper, Table 6 lists 10: see README, "Notes on the paper").
# The paper integrates 0..10 s sampled at 500 Hz and identifies on samples 501..1500 with p = 9.
/**:
  ros__parameters:
    # --- system description (shared by every tool and node) ---
    dofs: [x1, x2, x3]
    links: [f, g, h]
    forced: [x3]
    x1: {m: 50.0}
    x2: {m: 40.0}
    x3: {m: 20.0}
    f: {between: [ground, x1], spring: pwl, c: 10.0, k1: 5000.0, k2: 3000.0, xs: 0.01}
    g: {between: [x1, x2], spring: pwl, c: 10.0, k1: 3000.0, k2: 2000.0, xs: 0.02}
    h: {between: [x2, x3], spring: pwl, c: 10.0, k1: 2000.0, k2: 4000.0, xs: 0.02}
    # --- pwl_sim_node ---
    rate_hz: 500.0
    duration: 10.0
    excitation:
      x3: {type: harmonic, amplitude: 40.0, frequency: 2.5}
    substeps: 0                # RK4 steps per sample; 0 = default (8)
    noise: 0.0                 # measurement noise, fraction of each channel's RMS (paper: 0.05)
    seed: 0
    samples_per_message: 10
    realtime: true             # false: as fast as the subscribers take it, without loss
    wait_for_subscribers: -1   # -1: 0 when realtime, 1 otherwise
    exit_when_done: true
    # --- pwl_identifier_node ---
    window: 1000               # samples per identification window
    hop: 500                   # new samples between refits
    order: 9                   # highest odd Legendre order p (Eqs. 22-24)
    scheme: sequential         # joint | sequential (the paper's, a chain forced at one end)
    estimator: exact           # exact (exact-basis estimate) | two_step (paper's closed form)
    publish_untrusted: true    # untrusted windows on ~/estimate_untrusted (false: dropped)
    lowpass_hz: 0.0            # zero-phase low-pass inside each window, Hz; 0 = off
    denoise: auto              # noisy windows: noise levels, fused channels, IV fit; off = not
    sample_rate_hz: 0.0        # 0 = estimate from the stream
    align_tolerance: 0.25      # channels within this fraction of a period are one sample
    stale_timeout: 1.0         # s without a message before a topic is reported stale
    order_check: true          # also fit p + 2: warn when estimates move (truncation bias)
    max_order_sensitivity: 0.1   # relative move from p to p + 2 that is reported
    max_mse_ratio: 10.0        # a window's residual this far above the recent ones' is not trusted
    latest_only: false         # true: while a fit runs, keep only the newest window
    max_lag_windows: 2.0       # /diagnostics warns when a sample waits longer (windows)
