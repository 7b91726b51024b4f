# Training sets of the shipped model (davis346 + davis346_b + half + half_b + half_c + half_d, then davis346_c + half_e + davis346_e + half_g, then davis346_dusk; its phases 32 and 34 took the 15 older train sets at once, and phase 36, half of the shipped mean, the seven from davis346_g to half_nn) and its held-out val / test sets: `e2depth simulate --config params/sim_dataset.yaml --out data/sim_v2`
# One entry per dataset, written to OUT/<name>/ with its own train/val/test split (10 % / 10 % of
# the sequences). Keys are `e2depth simulate` options (`_` for `-`); `true` is a flag.
# Every dataset has its own seed: sequence i of a dataset is SeedSequence([seed, i]), so two
# datasets with one seed would share scenes.
datasets:
  # full DAVIS346 geometry, f ~ U(190, 230) px: what the node sees, mapped into the canonical camera
  davis346:
    seed: 2027
    sequences: 8
    seconds: 8
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: true
  # half resolution, f ~ U(95, 115) px: scenes at about the canonical camera itself (cheap to render)
  half:
    seed: 2028
    sequences: 12
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: true
  # more DAVIS346-geometry scenes of the widened world (variety 2), phase 8 of e2depth_sim_v4: phases 6-7,
  # trained on half-resolution data only, lost accuracy at night at this geometry, where the canonical transform
  # pools ~11 sensor pixels (and their noise events) into each network pixel; add it to existing data with
  # `e2depth simulate --config params/sim_dataset.yaml --out data/sim_v2 --datasets davis346_b`
  davis346_b:
    seed: 2029
    sequences: 12
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
  # half-resolution scenes for training round 4 (canonical f = 64 px, below both geometries, so a
  # 173 x 130 render at f ~ 100 px feeds the network as much detail as a 346 x 260 one, at a quarter
  # of the rendering): `e2depth simulate --config params/sim_dataset.yaml --out data/sim_v2 --datasets half_b`
  half_b:
    seed: 2030
    sequences: 24
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: true
  # 24 more of the same, first trained on in phase 6 of e2depth_sim_v4 (models/e2depth_sim_v9.md)
  half_c:
    seed: 2031
    sequences: 24
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: true
  # the widened world (variety 2): cross streets, highways, right turns at intersections, crawling and
  # long stops; first trained on in phase 7 of e2depth_sim_v4: `... --datasets half_d`
  half_d:
    seed: 2032
    sequences: 24
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
  # fresh widened-world scenes for training phase 10 (continued from e2depth_sim_v4 on these alone, so
  # that every training sample is unseen): mostly the DAVIS346 geometry, where night needs it
  davis346_c:
    seed: 2034
    sequences: 8
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  half_e:
    seed: 2033
    sequences: 12
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  # more fresh scenes for phase 11 (phase 10's 20 sequences held 2 open layouts, and it lost accuracy
  # on an open test scene): the same recipe with new seeds
  davis346_d:
    seed: 2035
    sequences: 8
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  half_f:
    seed: 2036
    sequences: 12
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  # open layouts only (parking lots, fields) for phase 14: phase 10's 20 sequences held 2 and it lost accuracy
  # on an open test scene through a depth-scale bias; c + e + these two hold 12 open of 30
  davis346_e:
    seed: 2037
    sequences: 4
    seconds: 6
    width: 346
    height: 260
    layout: open
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  half_g:
    seed: 2038
    sequences: 6
    seconds: 8
    width: 173
    height: 130
    layout: open
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  # more fresh scenes of the recipe's own layout mix for phase 15 (continued from e2depth_sim_v5 with phase 14's sets)
  davis346_f:
    seed: 2039
    sequences: 6
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  # dusk at the DAVIS346 geometry for phase 21: the random draws left the 28 train sequences at 346 x 260
  # with 5 dusk ones (13 day, 10 night), and dusk is the condition the model gets most wrong there
  davis346_dusk:
    seed: 2061
    sequences: 12
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  # highways at the DAVIS346 geometry for phase 22: 4 of the 40 train sequences at 346 x 260 are highways
  # (15-30 m/s), and the fast test sequences are where e2depth_sim_v6 loses to e2depth_sim_v5
  davis346_highway:
    seed: 2062
    sequences: 10
    seconds: 6
    width: 346
    height: 260
    layout: highway
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  # more dusk and night at the DAVIS346 geometry for phase 24: the 18 val346 sequences score worst at
  # dusk (abs_rel 0.38) and at night (delta1 0.49) with e2depth_sim_v6, and 12 dusk scenes (phase 21a)
  # were the only new data that helped alone
  davis346_dusk_b:
    seed: 2063
    sequences: 8
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  davis346_night:
    seed: 2064
    sequences: 8
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: night
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  # phase 31: the same widened world with contrast thresholds drawn from U(0.08, 0.6) instead of
  # U(0.15, 0.45): v6 loses most at C = 0.15 (card, known failure cases), and a sensor or generator
  # we have not seen may sit outside the default range on either side
  davis346_contrast:
    seed: 2065
    sequences: 12
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    contrast_range: [0.08, 0.6]
    split: train
  # phase 35: fresh scenes of the recipe's own mix, none of them seen by e2depth_sim_v8, for a short
  # fine-tune from it (a session that started without the 166 training sequences, whose rendering takes
  # about two hours on 2 cores): mostly the DAVIS346 geometry, with half-resolution scenes so that the
  # 173 x 130 tests do not lose what phase 14 lost when it fine-tuned on one geometry
  davis346_g:
    seed: 2066
    sequences: 12
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  davis346_h:
    seed: 2067
    sequences: 8
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  half_h:
    seed: 2068
    sequences: 12
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  # phase 36: more fresh scenes for a cycle on fresh data only (with phase 35's 32), so that its depth
  # distribution is the recipe's and not one small draw's; a third of the new ones without sensor noise (no shot
  # noise, leak or refractory period), because an unseen sensor or generator may be that clean, and
  # no training set had been (the noise-free night tests scored better than the noisy ones even so)
  davis346_i:
    seed: 2069
    sequences: 24
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  davis346_nn:
    seed: 2070
    sequences: 12
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    no_noise: true
    split: train
  half_i:
    seed: 2071
    sequences: 16
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  half_nn:
    seed: 2072
    sequences: 8
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    no_noise: true
    split: train
  # phase 38: a third fresh set (80 sequences, seeds 2073-2076) for a cycle from e2depth_sim_v9 and its mean
  # with v9, as phase 36 did from v8; that mean tied v9 on the tests and was not shipped (models/e2depth_sim_v9.md)
  davis346_j:
    seed: 2073
    sequences: 32
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  davis346_jn:
    seed: 2074
    sequences: 12
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    no_noise: true
    split: train
  half_j:
    seed: 2075
    sequences: 24
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  half_jn:
    seed: 2076
    sequences: 12
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    no_noise: true
    split: train
  # phase 39: 184 short (2 s) sequences, seeds 2077-2080, for more drawn camera heights and scenes per rendered
  # second; its mean with v9 gained abs_rel on the tests but lost delta1, and was not shipped (models/e2depth_sim_v9.md)
  davis346_k:
    seed: 2077
    sequences: 80
    seconds: 2
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  davis346_kn:
    seed: 2078
    sequences: 24
    seconds: 2
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    no_noise: true
    split: train
  half_k:
    seed: 2079
    sequences: 56
    seconds: 2
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    split: train
  half_kn:
    seed: 2080
    sequences: 24
    seconds: 2
    width: 173
    height: 130
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    no_noise: true
    split: train
  # held-out test sequences at the DAVIS346 geometry, one per lighting condition, as mcap bags for
  # `e2depth replay` (each is a one-sequence dataset: its single sequence sits in train/)
  test346_day:
    seed: 3001
    sequences: 1
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: day
    camera_height: [1.0, 2.4]
    variety: true
    format: both
  test346_dusk:
    seed: 3002
    sequences: 1
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: true
    format: both
  test346_night:
    seed: 3003
    sequences: 1
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: night
    camera_height: [1.0, 2.4]
    variety: true
    format: both
  # validation-only sets, four sequences per lighting condition of the widened world (the selection
  # set of phase 8, with the two DAVIS346-geometry val sequences)
  val_day:
    seed: 2040
    sequences: 4
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: day
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  val_dusk:
    seed: 2041
    sequences: 4
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  val_night:
    seed: 2042
    sequences: 4
    seconds: 8
    width: 173
    height: 130
    layout: random
    lighting: night
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  # held-out tests of the widened world (variety 2) at the DAVIS346 geometry: an avenue with a right
  # turn into a side street (day), and a highway at 20-30 m/s (dusk)
  test346_wide:
    seed: 3008
    sequences: 1
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    format: both
  test346_highway:
    seed: 3017
    sequences: 1
    seconds: 5
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: 2
    format: both
  # the even test split at the DAVIS346 geometry: four widened-world sequences per lighting condition
  # (the single test346_day/dusk/night sequences let one scene decide a condition)
  test346x4_day:
    seed: 3101
    sequences: 4
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: day
    camera_height: [1.0, 2.4]
    variety: 2
    split: test
    format: both
  test346x4_dusk:
    seed: 3102
    sequences: 4
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: 2
    split: test
    format: both
  test346x4_night:
    seed: 3103
    sequences: 4
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: night
    camera_height: [1.0, 2.4]
    variety: 2
    split: test
    format: both
  # the gate of phase 40 (models/e2depth_sim_v9.md): 12 fresh DAVIS346 tests per lighting condition and
  # 4 at 173 x 130, as shards: on the 19 tests above, the delta1 difference of two models in one lighting
  # condition has a standard error of 0.008-0.024, and those tests had gated every earlier candidate
  test346x12_day:
    seed: 3111
    sequences: 12
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: day
    camera_height: [1.0, 2.4]
    variety: 2
    split: test
  test346x12_dusk:
    seed: 3112
    sequences: 12
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: 2
    split: test
  test346x12_night:
    seed: 3113
    sequences: 12
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: night
    camera_height: [1.0, 2.4]
    variety: 2
    split: test
  test173x4_day:
    seed: 3121
    sequences: 4
    seconds: 6
    width: 173
    height: 130
    layout: random
    lighting: day
    camera_height: [1.0, 2.4]
    variety: 2
    split: test
  test173x4_dusk:
    seed: 3122
    sequences: 4
    seconds: 6
    width: 173
    height: 130
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: 2
    split: test
  test173x4_night:
    seed: 3123
    sequences: 4
    seconds: 6
    width: 173
    height: 130
    layout: random
    lighting: night
    camera_height: [1.0, 2.4]
    variety: 2
    split: test
  # validation at the DAVIS346 geometry, two widened-world sequences per lighting condition, as
  # shards (`e2depth evaluate` reads them): the 173 x 130 val sets misjudged night at 346 x 260 twice,
  # so the next selection rule scores these too
  val346_day:
    seed: 2050
    sequences: 2
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: day
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  val346_dusk:
    seed: 2051
    sequences: 2
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  val346_night:
    seed: 2052
    sequences: 2
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: night
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  # sequences 2-5 of the val346 seeds, so that with them each lighting condition has six: phases 17 and 18
  # showed that two per condition cannot separate checkpoints that differ by 0.01 in abs_rel
  val346_day_b:
    seed: 2050
    first_index: 2
    sequences: 4
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: day
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  val346_dusk_b:
    seed: 2051
    first_index: 2
    sequences: 4
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  val346_night_b:
    seed: 2052
    first_index: 2
    sequences: 4
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: night
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  # sequences 6-13 of the val346 seeds (42 with the 18 above): in phases 38 and 39 the 18 could not separate
  # candidates whose test scores differ by 0.01, or whose abs_rel and delta1 disagree
  val346_day_c:
    seed: 2050
    first_index: 6
    sequences: 8
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: day
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  val346_dusk_c:
    seed: 2051
    first_index: 6
    sequences: 8
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: dusk
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  val346_night_c:
    seed: 2052
    first_index: 6
    sequences: 8
    seconds: 6
    width: 346
    height: 260
    layout: random
    lighting: night
    camera_height: [1.0, 2.4]
    variety: 2
    split: val
  # the test sequence of `half` (index 11) rendered again at 346 x 260: the same scene, trajectory and
  # lighting with twice the focal length (f is drawn as U(190, 230) x width / 346): checks that the
  # canonical camera makes the depth independent of the sensor's pixel scale
  half_test_at_346:
    seed: 2028
    first_index: 11
    sequences: 1
    seconds: 8
    width: 346
    height: 260
    layout: random
    lighting: random
    camera_height: [1.0, 2.4]
    variety: true
    format: both
