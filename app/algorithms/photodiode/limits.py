"""What a photodiode receiver and its readings can physically be: the bounds the request schemas enforce.

One place for each bound and its reason (the schemas cite them in their field descriptions). Outside
these ranges a value is a unit error or a typo; the solvers would not crash on it (they answer
"numerical failure: …"), but the request is refused with a 422 naming the field instead.
"""

from __future__ import annotations

#: ceiling of a received power, a sigma or a raw sample, in any consistent unit: physical powers are W
#: (a photodiode under a 10 kW lamp receives well under 1 kW), calibrated units — ADC counts (< 2³²),
#: µW, nW, even pW of a ≤ 1 W signal — stay below 1e12. Beyond it the model's sums overflow float64.
MAX_POWER = 1e12
#: photodiode area, m²: from a 30 µm pixel (1e-9 m²) to a 10 × 10 cm solar-cell receiver (1e-2 m²);
#: Paper C and Komine use 1 cm² (1e-4 m²)
AREA_RANGE_M2 = (1e-9, 1e-2)
#: field-of-view semi-angle, degrees: narrower than 1° a receiver sees an LED only when aimed at it, and
#: an ideal CPC's gain n²/sin²Ψc would exceed 10⁴; 90° is a bare photodiode (a hemisphere)
FOV_RANGE_DEG = (1.0, 90.0)
#: refractive index of an ideal compound parabolic concentrator: real CPC materials are 1.3–2.5
#: (PMMA 1.49, glass 1.5–1.9, sapphire 1.77, ZnSe 2.4); 1 means no gain
CONCENTRATOR_INDEX_RANGE = (1.0, 3.0)
#: optical filter transmission Ts: a fraction, at most 1 (Paper C: Ts = 1), at least that of an optical
#: density 6 filter (1e-6) — anything darker is opaque and no LED would be seen
FILTER_GAIN_RANGE = (1e-6, 1.0)
#: O/E responsivity, A/W: silicon PIN diodes 0.3–0.65 A/W, deep-UV photodiodes down to ~0.01 A/W;
#: avalanche photodiodes with internal gain reach tens of A/W
RESPONSIVITY_RANGE_A_PER_W = (1e-3, 100.0)
#: sample and chip rates of a raw CDMA stream, Hz: a chip must last at least one sample, and front-end
#: ADCs run from ~1 S/s to 1 GS/s
RATE_RANGE_HZ = (1.0, 1e9)
