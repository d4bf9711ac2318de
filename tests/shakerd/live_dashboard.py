#!/usr/bin/env python3
"""Headless Chromium (Debian's chromium and chromium-driver, through Selenium) against the
dashboard of a running `shakerd run --live`: the page must show Γ updating, refuse to abort
when the confirmation is dismissed, change the setpoint through its form and show the new
setpoint, then stop the run from its button. Saves a screenshot. Prints a JSON report on
stdout; exits 1 with the reason on stderr.

Usage: live_dashboard.py --url http://127.0.0.1:PORT/ --token TOKEN --setpoint G
       --screenshot FILE
"""

import argparse
import contextlib
import json
import shutil
import sys
import time

from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By


def fail(why, driver=None, shot=None):
    if driver is not None and shot:
        driver.save_screenshot(shot)
    print(why, file=sys.stderr)
    sys.exit(1)


def wait(driver, cond, deadline_s, what, shot):
    t_end = time.monotonic() + deadline_s
    while time.monotonic() < t_end:
        v = cond()
        if v:
            return v
        time.sleep(0.1)
    fail(f"timed out ({deadline_s} s) waiting for {what}", driver, shot)


def number(driver, id_):
    try:
        return float(driver.find_element(By.ID, id_).text)
    except ValueError:
        return None


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--token", required=True)
    ap.add_argument("--setpoint", type=float, required=True)
    ap.add_argument("--screenshot", required=True)
    a = ap.parse_args()

    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    chromedriver = shutil.which("chromedriver")
    if not browser or not chromedriver:
        fail("chromium and chromedriver must be installed (Debian: chromium chromium-driver)")
    opts = webdriver.ChromeOptions()
    opts.binary_location = browser
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--window-size=1400,1000"):
        opts.add_argument(flag)
    driver = webdriver.Chrome(service=Service(chromedriver), options=opts)
    report = {}
    try:
        driver.get(a.url + "?token=" + a.token)
        shot = a.screenshot
        wait(driver, lambda: driver.find_element(By.ID, "link").text == "live", 20, "the event stream", shot)
        first = wait(driver, lambda: number(driver, "gamma"), 20, "a first Γ", shot)
        t_first = number(driver, "t")
        wait(
            driver,
            lambda: number(driver, "t") is not None and number(driver, "t") > t_first + 0.5,
            20,
            "Γ to update",
            shot,
        )
        report["gamma_first"] = first
        report["gamma_later"] = number(driver, "gamma")
        report["t_first"], report["t_later"] = t_first, number(driver, "t")

        # Abort asks first; dismissed, nothing is sent.
        driver.find_element(By.ID, "abort").click()
        alert = driver.switch_to.alert
        report["abort_confirmation"] = alert.text
        alert.dismiss()

        box = driver.find_element(By.ID, "setpoint-input")
        box.clear()
        box.send_keys(str(a.setpoint))
        driver.find_element(By.ID, "setpoint-send").click()
        reply = driver.find_element(By.ID, "reply")
        wait(driver, lambda: reply.get_attribute("data-ok") is not None, 20, "the command's reply", shot)
        report["reply"] = reply.text
        if reply.get_attribute("data-ok") != "true":
            fail(f"the page's setpoint was refused: {reply.text}", driver, shot)
        wait(
            driver,
            lambda: number(driver, "setpoint") is not None
            and abs(number(driver, "setpoint") - a.setpoint) < 5e-5,
            30,
            f"the page to show setpoint {a.setpoint}",
            shot,
        )
        # Let the chart draw a little of the new setpoint before the picture.
        time.sleep(1.0)
        report["setpoint_shown"] = number(driver, "setpoint")
        events = driver.find_element(By.ID, "events").find_elements(By.TAG_NAME, "div")
        report["events_shown"] = [e.text for e in events[:10]]
        # The run's events from before the page opened are there too (oldest last).
        times = []
        for e in events:
            with contextlib.suppress(ValueError, IndexError):
                times.append(float(e.text.split()[0]))
        report["earliest_event_t_s"] = min(times) if times else None
        driver.save_screenshot(shot)
        report["screenshot"] = shot

        driver.find_element(By.ID, "stop-send").click()
        wait(
            driver,
            lambda: reply.text.startswith("ok") and "stop" in reply.text,
            20,
            "the stop's reply",
            shot,
        )
        report["stop_reply"] = reply.text
        logs = driver.get_log("browser") if hasattr(driver, "get_log") else []
        report["console_errors"] = [m["message"] for m in logs if m.get("level") == "SEVERE"]
    finally:
        driver.quit()
    print(json.dumps(report))


if __name__ == "__main__":
    main()
