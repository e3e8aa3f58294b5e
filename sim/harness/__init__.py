"""The test harness: the closed loop, one run end to end, navigation, the site selectors,
the outcome judge and the rerun recording. It uses the world and the flight software
(hda, guidance), never the campaign layer."""
