"""The integrated-modelling analysis of the paper (sections 2-6), one pure module per study.

No ROS import anywhere below this package: `hexapod-ros analyze` runs on a laptop without ROS.
`report.run_analysis()` runs every study and writes the HTML, the PNG figures and the JSON.
"""
