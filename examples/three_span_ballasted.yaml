# A user's own bridge, written from docs/model-reference.md: three 15 m spans (6-51 m) under ballasted track on
# 0.6 m sleepers, measured over the first pier and at mid-span 2, with a voided sleeper next to mid-span 2 (gaps of
# 1 and 2 mm) against the intact track, at two speeds. Small enough for a quick run (one car, short lead-in/out).
# track.length is left out: it defaults to max(56 m, bridge.start + bridge end) = 57 m, covering the bridge;
# bridge.deck_type follows track.kind (ballasted: EN 1990 limit 3.5 m/s²). `ttbi validate` prints the layout.
name: three-span-ballasted
description: three 15 m spans, ballasted track, a voided sleeper at mid-span 2
base:
  bridge: {start: 6.0, spans: [15.0, 15.0, 15.0]}
  track: {kind: ballasted, sleeper_spacing: 0.6, lead_in: 20.0, lead_out: 10.0}
  train: {cars: 1}
  output:
    points: {P1: 21.0, M2: 28.5}   # over the pier between spans 1 and 2; mid-span 2
    keep_series: false
axes:
  train.speed: [50, 90]
  unsupported_sleepers:
    intact: []
    gap_1mm: [{x: 28.2, gap: 0.001}]
    gap_2mm: [{x: 28.2, gap: 0.002}]
