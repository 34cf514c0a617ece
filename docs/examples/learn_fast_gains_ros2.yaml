# Best gains of the mjx-hexa learn run docs/examples/learn_fast_run (evaluation 28); physical = learned / controller mass (Kt, Kv) or inertia (Kr, Kw).
hexa_impedance_controller:
  ros__parameters:
    kt_xx: 2.030571272358475
    kt_yy: 3.4253725735271376
    kt_zz: 3.4253725735271376
    kr_xx: 58.85815185403178
    kr_yy: 59.67774020290432
    kr_zz: 31.7998728005088
    kw_x: 9.809691975671964
    kw_y: 9.946290033817386
    kw_z: 5.2999788000848
    kv_x: 0.10057150489670125
    kv_y: 27.173913043478258
    kv_z: 27.173913043478258
    units:
      kt: "N/m"
      kr: "N m/rad"
      kw: "N m s/rad"
      kv: "N s/m"
    learned:
      kt_xx: 3.736251141139594
      kt_yy: 6.302685535289934
      kt_zz: 6.302685535289934
      kr_xx: 3.0
      kr_yy: 3.0
      kr_zz: 3.0
      kw_x: 0.5
      kw_y: 0.5
      kw_z: 0.5
      kv_x: 0.1850515690099303
      kv_y: 50.0
      kv_z: 50.0
    parameterisation: "source"
    scaled_by:
      mass_kg: 1.84
      inertia_kgm2: [0.05097, 0.05027, 0.09434]
    task:
      friction: 0.4
      radius_m: 0.15
      speed_mps: 0.3
      depth_m: 0.05
      center_y_m: 0.0
      center_z_m: 2.0
      shape: "circle"
    surface: "glass"
    source:
      run_dir: "docs/examples/learn_fast_run"
      evaluation: 28
      reward: -6.118499755859375
      tracking_error_m: 0.028172826394438744
