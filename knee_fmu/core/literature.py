"""Validation targets from the seed paper's Results (Schmitz & Piovesan).

Each target: case, angle (deg, None = every tested angle), literature range,
the seed model's value (or envelope) and a note on how the range was formed.
Units at this edge are mm, deg and BW, as the paper reports them.
"""

LAXITY_ANGLES_DEG = (0, 15, 30, 45, 60, 75, 90)

# (case, unit, {angle: (lit_min, lit_max, seed)}, envelope (lit_min, lit_max, seed_text))
LAXITY_TARGETS = {
    "anterior_100N": ("mm", {0: (1.5, 6.5, 2.5), 45: (3.0, 8.0, 4.5), 90: (2.0, 7.0, 0.5)}, (2.0, 9.0, "0.5-4.5")),
    "posterior_100N": ("mm", {0: (1.5, 7.0, 2.5), 30: (3.5, 9.0, 7.5), 90: (2.5, 6.0, 1.0)}, (1.5, 8.5, "0.5-7")),
    "internal_5Nm": ("deg", {0: (6.0, 15.0, 6.0), 60: (6.0, 22.0, 21.0)}, (5.0, 22.0, "6-20")),
    "external_5Nm": ("deg", {0: (5.0, 15.0, 9.0), 75: (10.0, 22.0, 24.0)}, (0.0, 21.0, "10-21")),
    "adduction_10Nm": ("deg", {}, (1.0, 13.0, "0.5-5")),
    "abduction_10Nm": ("deg", {0: (2.0, 8.0, 1.0)}, (2.0, 14.0, "2-6")),
}

# passive flexion, at the most flexed angle: seed value +/- its largest deviation from the cadaver data
PASSIVE_END_TARGETS = {
    "passive_adduction": ("deg", 3.0, 2.0),
    "passive_internal_rotation": ("deg", 15.0, 7.0),
    "passive_acl_anterior": ("mm", -28.0, 1.0),     # 28 mm posterior
    "passive_acl_superior": ("mm", 2.5, 12.0),
    "passive_acl_lateral": ("mm", -6.0, 4.0),       # 6 mm medial
}

# contact in passive flexion (BW): swing-phase implant value (Kutzner/Fregly data) +/- 0.1
CONTACT_TARGETS = {
    5: {"medial": (0.6, 0.6), "lateral": (0.6, 0.6)},      # (literature value, seed value)
    60: {"medial": (0.22, 0.2), "lateral": (0.22, 0.1)},
}
CONTACT_TOLERANCE = 0.1
STRAIN_LIMIT = 0.10          # physiological limit of ligament strain (seed ref. [66])
SEED_MAX_STRAIN = {"passive": 12.0, "laxity": 10.0}   # %

# tibiofemoral contact in level walking measured with instrumented knee implants (BW = body weight), for the gait plots
GAIT_CONTACT_LITERATURE = {
    # Kutzner I, Heinlein B, Graichen F, et al. Loading of the knee joint during activities of daily living measured
    # in vivo in five subjects. J Biomech 2010;43:2164-2173: average peak resultant force in walking 261 % BW.
    "stance_peak_total_bw_mean": 2.61,
    "stance_peak_total_mean_source": "Kutzner et al. 2010",
    # the 2-3 BW range of walking peaks across instrumented-implant subjects (Kutzner et al. 2010; Fregly BJ et al.
    # Grand challenge competition to predict in vivo knee loads, J Orthop Res 2012;30:503-513), as in the cosim summary
    "stance_peak_total_bw_range": (2.0, 3.0),
    "stance_peak_total_source": "Kutzner 2010; Fregly 2012",
    # swing phase near 60 deg flexion, per compartment (implant swing data as used by the seed, CONTACT_TARGETS)
    "swing_60deg_compartment_bw": CONTACT_TARGETS[60]["medial"][0],
    "swing_source": "implant swing data, seed ref. [14]",
}

# tibiofemoral contact area and pressure of loaded cadaver knees, for the validate contact panels and the gait summary.
# Fukubayashi T, Kurosawa H. The contact area and pressure distribution pattern of the knee: a study of normal and
# osteoarthrotic knee joints. Acta Orthop Scand 1980;51:871-879 (seven knees, 0 deg flexion, casting method and
# pressure-sensitive sheets): at 1000 N the whole-knee contact area was 1150 mm2 with the menisci and 520 mm2 without
# them (the menisci covered 70 % of it); the peak pressure 3 MPa with and 6 MPa without. The model has no menisci, so
# its cartilage-to-cartilage contact compares with the meniscectomy numbers; per compartment the totals are halved
# (an equal split, an assumption: the paper reports the whole knee).
CADAVER_CONTACT = {
    "source": "Fukubayashi & Kurosawa 1980 (Acta Orthop Scand 51:871), cadaver, 1000 N, 0 deg",
    "load_N": 1000.0, "flexion_deg": 0.0,
    "area_total_mm2": {"intact": 1150.0, "menisci removed": 520.0},
    "peak_pressure_MPa": {"intact": 3.0, "menisci removed": 6.0},
}
#: mean pressure (MPa) = load / whole-knee area
CADAVER_MEAN_PRESSURE_MPA = {k: CADAVER_CONTACT["load_N"] / a for k, a in CADAVER_CONTACT["area_total_mm2"].items()}
#: per-compartment area (mm2): half the whole-knee area
CADAVER_COMPARTMENT_AREA_MM2 = {k: a / 2.0 for k, a in CADAVER_CONTACT["area_total_mm2"].items()}
# the project's targets for the gait cycle, printed beside the model (not literature values)
GAIT_TARGETS = {"peak_total_contact_bw": (2.0, 3.5), "min_compartment_bw": 0.02, "stance_ir_range_deg": 12.0,
                "peak_stance_mean_pressure_MPa": 15.0}
# passive internal rotation 0 -> 100 deg: the screw-home sign (a project target; the seed's 15 +/- 7 deg at 100 deg)
PASSIVE_IR_CHANGE_MIN_DEG = 5.0
# tibiofemoral secondary motion through the stance of level walking, measured in vivo (bone-based, not skin markers).
# Kefala V, Cyr AJ, Harris MD, Hume DR, Davidson BS, Kim RH, Shelburne KB. Assessment of knee kinematics in older adults
# using high-speed stereo radiography. Med Sci Sports Exerc 2017;49(11):2260-2267 (eight healthy subjects over 55 yr):
# internal-external rotation and anterior-posterior translation ranges of motion through stance in normal walking averaged
# 3.6 +/- 1.1 deg and 3.4 +/- 1.57 mm (mean +/- SD across subjects). The study gives RANGES, not absolute curves: the gait
# report draws each as a band of that width about the model's own stance mean.
STANCE_KINEMATICS_IN_VIVO = {
    "source": "Kefala et al. 2017 (Med Sci Sports Exerc 49:2260), high-speed stereo radiography, 8 healthy adults > 55 yr, "
              "level walking",
    "short": "Kefala et al. 2017",
    # (mean, SD) of the range of motion through stance
    "internal_rotation_range_deg": (3.6, 1.1),
    "anterior_translation_range_mm": (3.4, 1.57),
}
# Where the knee pivots axially in the stance of level walking, measured in vivo: Koo S, Andriacchi TP. The knee joint
# center of rotation is predominantly on the lateral side during normal walking. J Biomech 2008;41(6):1269-1273 (46
# normal knees, point cluster technique; the centre of rotation of the femur's medial-lateral axis relative to the tibia
# over stance): the average centre lay in the lateral compartment for all 46 knees, and the instantaneous centre was on
# the medial side on average less than 25 % of the stance phase (the abstract's numbers; the paper's positions in mm were
# not read here).
KNEE_PIVOT_IN_VIVO = {
    "source": "Koo & Andriacchi 2008 (J Biomech 41:1269), point cluster technique, 46 normal knees, level walking",
    "short": "Koo & Andriacchi 2008",
    "finding": "average centre of rotation in the lateral compartment in 46 of 46 knees; instantaneous centre medial "
               "in less than 25 % of stance on average",
    "instantaneous_medial_share_below": 0.25,
}
