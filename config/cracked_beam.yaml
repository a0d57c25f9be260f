# A cracked beam (breathing crack): 2 x'' + 10 x' + f(x) = u, f bilinear with its knot at zero:
# k1 = 20 000 N/m for x < 0 (crack open), k2 = 30 000 N/m for x > 0 (crack closed);
# u = 20 sin(20 pi t) N. Identify on samples 2000..2999, p = 9.
/**:
  ros__parameters:
    # --- system description (shared by every tool and node) ---
    dofs: [x]
    links: [f]
    forced: [x]
    x: {m: 2.0}                          # true values: used by pwl_sim, ignored by the identifier
    f: {between: [ground, x], spring: bilinear, c: 10.0, k1: 20000.0, k2: 30000.0, xs: 0.0}
    # --- pwl_sim_node ---
    rate_hz: 1000.0
    duration: 4.0
    excitation:
      x: {type: harmonic, amplitude: 20.0, frequency: 10.0}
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
    scheme: joint              # joint | sequential (the paper's, a chain forced at one end)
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
